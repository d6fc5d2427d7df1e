"""report.html (uuvpid.study.html_report): parses, names every controller and scenario, embeds the
run's numbers; rendered headless by chromium when it is on PATH."""

import json
import shutil
import subprocess
from html.parser import HTMLParser

import numpy as np
import pytest

from test_animate import _run
from uuvpid.study.html_report import MAX_POINTS, write_html_report
from uuvpid.study.metrics import squared_error


class _Page(HTMLParser):
    def __init__(self):
        super().__init__()
        self.blocks, self._cur, self.text = [], None, []

    def handle_starttag(self, tag, attrs):
        if tag == "script":
            self._cur = [dict(attrs), ""]

    def handle_endtag(self, tag):
        if tag == "script" and self._cur is not None:
            self.blocks.append(tuple(self._cur))
            self._cur = None

    def handle_data(self, data):
        if self._cur is not None:
            self._cur[1] += data
        else:
            self.text.append(data)


def _page(path):
    p = _Page()
    p.feed(path.read_text(encoding="utf-8"))
    p.close()
    return p


@pytest.mark.parametrize("interactive", [False, True])
def test_html_holds_the_run(tmp_path, interactive):
    if interactive:
        pytest.importorskip("plotly")
    run, arr = _run(tmp_path)
    out = write_html_report(run, interactive=interactive)
    page = _page(out)
    metrics = json.loads((run / "metrics.json").read_text())
    emb = [b for a, b in page.blocks if a.get("id") == "uuvpid-metrics"]
    assert json.loads(emb[0]) == metrics
    text = " ".join(page.text)
    for s, per in metrics.items():
        assert s in text
        for c in per:
            assert c in text
    figs = {a["data-name"]: json.loads(b) for a, b in page.blocks if a.get("class") == "uuvpid-figure"}
    if not interactive:
        assert not figs
        return
    for s in metrics:
        assert f"mse_{s}" in figs and f"trajectory_{s}" in figs
        fig = figs[f"mse_{s}"]
        for c, trace in zip(("naive", "lb"), fig["data"]):
            mean = squared_error(arr[f"{s}__{c}__eta"].astype(float)).mean(axis=0)
            assert len(trace["y"]) <= MAX_POINTS
            assert np.array_equal(np.array(trace["y"]), mean[:: -(-mean.shape[0] // MAX_POINTS)])
        tr = [t for t in figs[f"trajectory_{s}"]["data"] if t.get("meta", {}).get("episode") == 1]
        eta = arr[f"{s}__{tr[0]['meta']['controller']}__eta"][1]
        assert np.array_equal(np.array(tr[0]["z"], dtype=np.float32), eta[::2, 2])


def test_chromium_renders_without_script_errors(tmp_path):
    exe = next(
        (shutil.which(n) for n in ("chromium", "chromium-browser", "google-chrome") if shutil.which(n)), None
    )
    if exe is None:
        pytest.skip("no chromium on PATH")
    pytest.importorskip("plotly")
    run, _ = _run(tmp_path)
    out = write_html_report(run, interactive=True)
    p = subprocess.run(
        [exe, "--headless", "--disable-gpu", "--no-sandbox", "--enable-logging=stderr", "--v=0",
         "--virtual-time-budget=5000", "--dump-dom", out.as_uri()],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert p.returncode == 0
    assert "Uncaught" not in p.stderr and "main-svg" in p.stdout  # plotly drew its SVG
