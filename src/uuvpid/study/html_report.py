"""``report.html``: the Markdown report of a run as one self-contained page that opens offline.

The page holds the text and tables of ``report.md`` (`uuvpid.study.report`), ``metrics.json``
verbatim in a ``<script type="application/json" id="uuvpid-metrics">`` block, and the figures:

- with plotly (extra ``html``): interactive figures whose data are embedded as JSON blocks
  (``<script type="application/json" class="uuvpid-figure">``) and drawn by plotly.js, embedded
  too: the training curves with the validation cost, per scenario the MSE vs time and a 3-D
  trajectory view (every controller on one episode, an episode picker). Clicking a legend entry
  toggles a controller. Long series are decimated for display (at most `MAX_POINTS` points per
  curve; the page says so), the numbers are those of ``timeseries.npz`` (float32) otherwise;
- without plotly, the PNGs of ``figures/`` inlined (data URIs) where ``report.md`` shows them.

No numba: `uuvpid plot` writes the page too (docs/architecture.md §1).
"""

from __future__ import annotations

import base64
import html
import json
import re
import warnings
from pathlib import Path

import numpy as np

from ..control.registry import order as _order
from ..control.registry import spec
from .metrics import controllers_of, squared_error

__all__ = ["MAX_POINTS", "have_plotly", "write_html_report"]

MAX_POINTS = 400  # per displayed curve: 20 episodes x 5 controllers x 3 scenarios stay a few MB


def have_plotly() -> bool:
    try:
        import plotly  # noqa: F401
    except ImportError:
        return False
    return True


def _stride(n: int) -> int:
    return max(1, -(-n // MAX_POINTS))


def _dec(a: np.ndarray, stride: int) -> list:
    """Every ``stride``-th value as a JSON list (NaN as null), exactly. float32 data are written as
    their shortest float32 repr (read back as float32, the same number; half the characters)."""
    a = np.asarray(a)[::stride]
    if a.dtype == np.float32:
        return [None if not np.isfinite(v) else float(str(v)) for v in a]
    return [None if not np.isfinite(v) else float(v) for v in a.astype(np.float64)]


def _inline(text: str) -> str:
    t = html.escape(text, quote=False)
    t = re.sub(r"`([^`]+)`", r"<code>\1</code>", t)
    t = re.sub(r"\*\*([^*]+)\*\*", r"<strong>\1</strong>", t)
    return re.sub(r"(?<![*\w])\*([^*\s][^*]*)\*(?!\w)", r"<em>\1</em>", t)


def _markdown(md: str, image) -> str:
    """The subset of Markdown that `uuvpid.study.report` writes: headings, paragraphs, lists,
    tables, images (``image(src, alt)`` gives their HTML)."""
    out: list[str] = []
    lines = md.splitlines()
    i = 0
    while i < len(lines):
        ln = lines[i]
        if not ln.strip():
            i += 1
        elif m := re.fullmatch(r"(#{1,6}) (.*)", ln):
            n = len(m[1])
            out.append(f"<h{n}>{_inline(m[2])}</h{n}>")
            i += 1
        elif m := re.fullmatch(r"!\[(.*?)\]\((.*?)\)", ln.strip()):
            out.append(image(m[2], m[1]))
            i += 1
        elif ln.startswith("|"):
            rows = []
            while i < len(lines) and lines[i].startswith("|"):
                rows.append([c.strip() for c in lines[i].strip().strip("|").split("|")])
                i += 1
            body = [r for r in rows[1:] if not all(re.fullmatch(r":?-+:?", c) for c in r)]
            head = "".join(f"<th>{_inline(c)}</th>" for c in rows[0])
            trs = "".join("<tr>" + "".join(f"<td>{_inline(c)}</td>" for c in r) + "</tr>" for r in body)
            out.append(f"<table><thead><tr>{head}</tr></thead><tbody>{trs}</tbody></table>")
        elif re.match(r"\s*[-*] ", ln):
            items = []
            while i < len(lines) and re.match(r"\s*[-*] ", lines[i]):
                items.append(re.sub(r"^\s*[-*] ", "", lines[i]))
                i += 1
            out.append("<ul>" + "".join(f"<li>{_inline(x)}</li>" for x in items) + "</ul>")
        else:
            para = []
            while i < len(lines) and lines[i].strip() and not re.match(r"(#|\||!\[|\s*[-*] )", lines[i]):
                para.append(lines[i])
                i += 1
            out.append(f"<p>{_inline(' '.join(para))}</p>")
    return "\n".join(out)


def _figure(name: str, data: list, layout: dict) -> str:
    spec_json = json.dumps({"data": data, "layout": layout}, allow_nan=False).replace("</", "<\\/")
    return (
        f'<div class="plot" id="fig-{name}"></div>\n'
        f'<script type="application/json" class="uuvpid-figure" data-name="{name}">{spec_json}</script>'
    )


def _training_figure(logs: dict) -> str:
    data = []
    for v in _order(list(logs)):
        d, s = logs[v], spec(v)
        ep = [float(x) for x in d["epoch"]]
        for key, dash in (
            ("best_cost", "solid"),
            ("elite_mean_cost", "dash"),
            ("population_mean_cost", "dot"),
        ):
            if key in d:
                y = _dec(d[key], 1)
                data.append(
                    {
                        "type": "scatter",
                        "mode": "lines",
                        "x": ep,
                        "y": y,
                        "name": f"{s.label}: {key}",
                        "legendgroup": v,
                        "line": {"color": s.color, "dash": dash},
                    }
                )
        if "validation_cost" in d:
            val = np.asarray(d["validation_cost"], float)
            ok = np.isfinite(val)
            data.append(
                {
                    "type": "scatter",
                    "mode": "markers",
                    "x": [ep[j] for j in np.flatnonzero(ok)],
                    "y": [float(x) for x in val[ok]],
                    "name": f"{s.label}: validation cost",
                    "legendgroup": v,
                    "marker": {"color": s.color, "symbol": "diamond", "size": 8},
                }
            )
    layout = {
        "title": "Training curves (validation cost: diamonds)",
        "xaxis": {"title": "epoch"},
        "yaxis": {"title": "cost J per training episode", "type": "log"},
        "height": 450,
    }
    return _figure("training", data, layout)


def _mse_figure(s: str, ts: dict, ctrls: list[str], dt: float) -> str:
    data = []
    for c in ctrls:
        e2 = squared_error(np.asarray(ts[f"{s}__{c}"]["eta"], dtype=float))
        with warnings.catch_warnings():  # a step where every episode has diverged: NaN, a gap
            warnings.simplefilter("ignore", RuntimeWarning)
            mean = np.nanmean(e2, axis=0)
        st = _stride(mean.shape[0])
        t = [round(k * dt, 6) for k in range(0, mean.shape[0], st)]
        data.append(
            {
                "type": "scatter",
                "mode": "lines",
                "x": t,
                "y": _dec(mean, st),
                "name": spec(c).label,
                "legendgroup": c,
                "line": {"color": spec(c).color},
            }
        )
    layout = {
        "title": f"Squared set-point error, {s} (mean over episodes)",
        "xaxis": {"title": "time [s]"},
        "yaxis": {"title": "1/6 Σ e_i² [m², rad²]", "type": "log"},
        "height": 420,
    }
    return _figure(f"mse_{s}", data, layout)


def _trajectory_figure(s: str, ts: dict, ctrls: list[str]) -> str:
    """Every controller on one episode in 3-D (east, north, depth down), a dropdown per episode."""
    E = min(ts[f"{s}__{c}"]["eta"].shape[0] for c in ctrls)
    data: list = [
        {
            "type": "scatter3d",
            "mode": "markers",
            "x": [0],
            "y": [0],
            "z": [0],
            "name": "set-point",
            "marker": {"color": "black", "symbol": "x", "size": 5},
        }
    ]
    for e in range(E):
        for c in ctrls:
            eta = np.asarray(ts[f"{s}__{c}"]["eta"][e])
            st = 2 * _stride(eta.shape[0])  # 3-D: half the points, E episodes of each controller
            data.append(
                {
                    "type": "scatter3d",
                    "mode": "lines",
                    "x": _dec(eta[:, 1], st),
                    "y": _dec(eta[:, 0], st),
                    "z": _dec(eta[:, 2], st),
                    "name": spec(c).label,
                    "legendgroup": c,
                    "visible": e == 0,
                    "meta": {"episode": e, "controller": c},
                    "line": {"color": spec(c).color, "width": 4},
                }
            )
    n = len(ctrls)
    buttons = [
        {
            "label": f"episode {e}",
            "method": "restyle",
            "args": [{"visible": [True] + [j // n == e for j in range(E * n)]}],
        }
        for e in range(E)
    ]
    layout = {
        "title": f"3-D trajectories, {s}",
        "height": 560,
        "updatemenus": [{"buttons": buttons, "x": 0, "y": 1.08}],
        "scene": {
            "xaxis": {"title": "east [m]"},
            "yaxis": {"title": "north [m]"},
            "zaxis": {"title": "depth [m] (down)", "autorange": "reversed"},
            "aspectmode": "data",
        },
    }
    return _figure(f"trajectory_{s}", data, layout)


_CSS = (
    "body{font-family:sans-serif;max-width:1100px;margin:2em auto;padding:0 1em;line-height:1.45}"
    "table{border-collapse:collapse;font-size:0.85em;margin:1em 0}"
    "td,th{border:1px solid #bbb;padding:2px 6px}"
    "th{background:#eee}img{max-width:100%}code{background:#f4f4f4;padding:0 2px}.note{color:#555}"
)
_DRAW = (
    "document.querySelectorAll('script.uuvpid-figure').forEach(function(el){"
    "var f=JSON.parse(el.textContent);Plotly.newPlot('fig-'+el.dataset.name,f.data,f.layout,"
    "{responsive:true});});"
)


def write_html_report(run_dir: str | Path, *, interactive: bool | None = None) -> Path:
    """Write ``run_dir/report.html`` (after ``report.md``); ``interactive`` defaults to whether plotly
    is installed. Returns its path."""
    from ..fileio import atomic_write_text
    from ..rundir import RunDir
    from .plots import _run_dt_and_steps, read_train_logs

    run, rd = Path(run_dir), RunDir(run_dir)
    metrics = rd.read_metrics()
    ts = rd.read_timeseries() if rd.timeseries.is_file() else {}
    dt, _ = _run_dt_and_steps(run)
    interactive = have_plotly() if interactive is None else interactive
    md = rd.report.read_text(encoding="utf-8") if rd.report.is_file() else ""
    logs = read_train_logs(rd.train())
    placed: set[str] = set()

    def image(src: str, alt: str) -> str:
        name = Path(src).name
        if interactive and name == "training_curve.png" and logs:
            placed.add("training")
            return _training_figure(logs)
        if interactive and (m := re.fullmatch(r"mse_(.+)\.png", name)) and m[1] in metrics:
            ctrls = [c for c in _order(controllers_of(metrics[m[1]])) if f"{m[1]}__{c}" in ts]
            placed.add(m[1])
            return _mse_figure(m[1], ts, ctrls, dt) + "\n" + _trajectory_figure(m[1], ts, ctrls)
        p = run / src
        if not p.is_file():
            return f"<p class='note'>(figure {html.escape(src)} not found)</p>"
        b64 = base64.b64encode(p.read_bytes()).decode("ascii")
        return f'<figure><img alt="{html.escape(alt)}" src="data:image/png;base64,{b64}"></figure>'

    body = _markdown(md, image) if md else "<h1>uuvpid report</h1>"
    extra = []
    for s, per in metrics.items():  # a report without the figure lines still gets its views
        ctrls = [c for c in _order(controllers_of(per)) if f"{s}__{c}" in ts]
        if interactive and s not in placed and ctrls:
            extra.append(
                f"<h3>{html.escape(s)}</h3>"
                + _mse_figure(s, ts, ctrls, dt)
                + _trajectory_figure(s, ts, ctrls)
            )
    if interactive and logs and "training" not in placed:
        extra.append(_training_figure(logs))
    note = (
        f"<p class='note'>Interactive figures (plotly): click a legend entry to hide or show a controller; "
        f"long series are decimated for display to at most {MAX_POINTS} points per curve "
        f"({MAX_POINTS // 2} in the 3-D views).</p>"
        if interactive
        else "<p class='note'>Static figures (install plotly, extra <code>html</code>, "
        "for interactive ones).</p>"
    )
    names = sorted({c for per in metrics.values() for c in controllers_of(per)})
    index = "<p class='note'>Scenarios: " + ", ".join(f"<code>{html.escape(s)}</code>" for s in metrics)
    index += "; controllers: " + ", ".join(f"<code>{html.escape(c)}</code>" for c in names) + ".</p>"
    mjson = json.dumps(metrics, allow_nan=False).replace("</", "<\\/")
    js = ""
    if interactive:
        from plotly.offline import get_plotlyjs

        js = f"<script>{get_plotlyjs()}</script>\n"
        js += f"<script>window.addEventListener('load',function(){{{_DRAW}}});</script>"
    page = (
        "<!DOCTYPE html>\n<html lang='en'><head><meta charset='utf-8'><title>uuvpid report</title>"
        f"<style>{_CSS}</style></head><body>\n{note}\n{index}\n{body}\n{''.join(extra)}\n"
        f'<script type="application/json" id="uuvpid-metrics">{mjson}</script>\n{js}\n</body></html>\n'
    )
    out = rd.report_html
    atomic_write_text(out, page)
    return out
