"""`uuvpid sweep`: the sweep file, cell ids, the resumable store, the statistics, and Ray for real.

The Ray tests start a two-node Ray cluster on this machine (`ray.cluster_utils.Cluster`), every
node bound to 127.0.0.1, and check that cells run on both nodes, that a worker killed mid-cell
is survived by a retry, that a re-run after a killed driver recomputes no finished cell, and
that Ray and the serial executor give the same bytes. Nothing listens beyond the loopback
address (checked on the cluster's sockets); Ray's files go to a temporary directory.
"""

from __future__ import annotations

import contextlib
import io
import ipaddress
import json
import os
import secrets
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from uuvpid.cli import main
from uuvpid.study import sweep as sweep_mod
from uuvpid.study import sweep_executors
from uuvpid.study.sweep import SerialExecutor, load_sweep, make_sweep, parse_sweep, run_sweep
from uuvpid.study.sweep_stats import bootstrap_ci, describe, paired_across_seeds

# Ray resolves "127.0.0.1" to this machine's network address unless this is set when ray is
# first imported; with it, every node and driver of these tests stays on the loopback address.
os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "quick-sweep.toml"
ISSUE_EXAMPLE = """preset = "quick"
[grid]
seed = [0, 1]
variant = ["lb", "lb_constrained"]
[evaluate]
scenarios = ["nominal"]
"""
# a few seconds per sweep: the quick preset with tiny budgets
TINY = """preset = "quick"
[config.train]
epochs = 2
steps = 40
validation_episodes = 2
[config.cem]
popsize = 10
[evaluate]
scenarios = ["nominal", "sensor_noise"]
episodes = 2
steps = 40
"""


def _cli(argv) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            rc = main([str(a) for a in argv])
        except SystemExit as exc:
            rc = exc.code
    return rc, out.getvalue(), err.getvalue()


def _files(root: Path) -> dict:
    """{relative path: (bytes, mtime)} of every file under root."""
    return {
        str(p.relative_to(root)): (p.read_bytes(), p.stat().st_mtime_ns)
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


def _write(tmp_path: Path, grid: str, base: str = TINY, name: str = "s.toml") -> Path:
    p = tmp_path / name
    p.write_text(base + "[grid]\n" + grid)
    return p


# ---------------------------------------------------------------------------------------------
# the sweep file


def test_example_is_the_issue_text_and_expands_to_four_cells():
    assert EXAMPLE.read_text() == ISSUE_EXAMPLE
    sw = load_sweep(EXAMPLE)
    assert sw.columns == ("seed", "variant")
    assert [(c.seed, c.variant) for c in sw.cells] == [
        (0, "lb"),
        (0, "lb_constrained"),
        (1, "lb"),
        (1, "lb_constrained"),
    ]
    assert sw.scenarios == ("nominal",) and sw.evaluation_seed == 0
    for c in sw.cells:
        cfg = c.config
        assert cfg.seed == c.seed and cfg.variant == c.variant and cfg.name == "quick"
        assert cfg.evaluate.controllers == ("naive", c.variant) and cfg.evaluate.floor is False
    assert cfg.policy.positive_actions is True  # lb_constrained's switch is applied
    assert len({c.id for c in sw.cells}) == 4
    assert [c.id for c in load_sweep(EXAMPLE).cells] == [c.id for c in sw.cells]  # stable


def test_grid_keys_dotted_shorthands_and_ids(tmp_path):
    sw = load_sweep(
        _write(
            tmp_path,
            'seed = [3]\nvariant = ["lb"]\ncem.popsize = [10, 20]\n'
            '"train.steps" = [40, 50]\nvehicle = ["rexrov2-simple"]\n',
        )
    )
    assert sw.columns == ("seed", "variant", "cem.popsize", "train.steps", "vehicle")
    assert len(sw.cells) == 4
    c = sw.cells[-1]
    assert (c.config.cem.popsize, c.config.train.steps) == (20, 50)
    assert c.config.vehicle.plant == c.config.vehicle.model == "rexrov2-simple"
    # the grid's value wins over a budget the base sets for the variant itself
    base = TINY + "[config.variants.lb.train]\nepochs = 7\n"
    sw2 = load_sweep(_write(tmp_path, 'variant = ["lb", "lb_constrained"]\n"train.epochs" = [3]\n', base))
    assert [c.config.train.epochs for c in sw2.cells] == [3, 3]
    # an id is the hash of the resolved config: a new grid value leaves the other ids as they were
    ids = {c.values["seed"]: c.id for c in load_sweep(_write(tmp_path, "seed = [0, 1]\n")).cells}
    ids2 = {c.values["seed"]: c.id for c in load_sweep(_write(tmp_path, "seed = [1, 0, 2]\n")).cells}
    assert ids2[0] == ids[0] and ids2[1] == ids[1] and ids2[2] not in ids.values()
    longer = TINY.replace("epochs = 2", "epochs = 3")
    ids3 = [c.id for c in load_sweep(_write(tmp_path, "seed = [0, 1]\n", longer)).cells]
    assert not set(ids3) & set(ids.values())
    # the default variants are those the base config trains; the residual trains its base too
    sw3 = parse_sweep({"preset": "tuned", "grid": {"variant": ["residual_certified"]}})
    assert list(sw3.cells[0].configs) == ["constant_certified", "residual_certified"]
    assert [c.variant for c in load_sweep(_write(tmp_path, "")).cells] == ["lb", "lb_constrained"]


BAD = [
    ('preset = "quick"\nfoo = 1\n', "unknown top-level key(s): foo"),
    ('preset = "nope"\n', "nope"),
    ('preset = "quick"\n[config.train]\nepochs = 0\n', "train.epochs"),
    ('preset = "quick"\n[evaluate]\nfoo = 1\n', "evaluate: unknown key(s): foo"),
    ('preset = "quick"\n[evaluate]\nscenarios = ["nope"]\n', "evaluate.scenarios"),
    ('preset = "quick"\n[evaluate]\nseed = -1\n', "evaluate.seed"),
    ('preset = "quick"\n[grid]\ncem.popsiz = [10]\n', "grid.cem.popsiz"),
    ('preset = "quick"\n[grid]\nfoo = [1]\n', "grid.foo"),
    ('preset = "quick"\n[grid]\ncem.popsize = [1]\n', "cem.popsize"),
    ('preset = "quick"\n[grid]\ntrain.steps = [0]\n', "train.steps"),
    ('preset = "quick"\n[grid]\nvariant = ["nope"]\n', "grid.variant"),
    ('preset = "quick"\n[grid]\nseed = 3\n', "grid.seed"),
    ('preset = "quick"\n[grid]\nseed = []\n', "grid.seed"),
    ('preset = "quick"\n[grid]\nseed = [0, 0]\n', "grid.seed"),
    ('preset = "quick"\n[grid]\nseed = [-1]\n', "grid.seed"),
    ('preset = "quick"\n[grid]\nevaluate.controllers = [["naive"]]\n', "grid.evaluate.controllers"),
    ('preset = "quick"\n[grid]\nvehicle = ["nope"]\n', "vehicle"),
    ('preset = "quick"\n[grid]\noptimizer = ["cmaes"]\ncem.popsize = [10]\n', "[cem]"),
    ('preset = "quick"\n[grid]\nscenarios.nominal.nope = [1.0]\n', "grid.scenarios.nominal.nope"),
    ('preset = "quick"\n[grid\n', "invalid TOML"),
]


@pytest.mark.parametrize("text,key", BAD, ids=[k for _, k in BAD])
def test_bad_sweep_file_names_the_key_and_writes_nothing(tmp_path, text, key):
    f = tmp_path / "bad.toml"
    f.write_text(text)
    rc, out, err = _cli(["sweep", f, "--out", tmp_path / "out", "--executor", "serial"])
    assert rc == 2, err
    assert err.startswith("uuvpid sweep: error:") and key in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "out").exists()


def test_bad_flags_and_directories(tmp_path, monkeypatch):
    f = _write(tmp_path, "seed = [0]\n")
    for argv, msg in (
        (["--max-retries", "-1"], "--max-retries"),
        (["--cpus-per-cell", "0"], "--cpus-per-cell"),
        (["--executor", "serial", "--address", "auto"], "--address"),
    ):
        rc, _, err = _cli(["sweep", f, "--out", tmp_path / "o", *argv])
        assert rc == 2 and msg in err, err
    other = tmp_path / "other"
    other.mkdir()
    (other / "x").write_text("keep")
    rc, _, err = _cli(["sweep", f, "--out", other, "--executor", "serial"])
    assert rc == 2 and "not a sweep directory" in err and (other / "x").read_text() == "keep"
    # Ray is an optional extra: without it, a message naming the extra, before anything is written
    monkeypatch.setitem(sys.modules, "ray", None)
    rc, _, err = _cli(["sweep", f, "--out", tmp_path / "o"])
    assert rc == 2 and "uuvpid[distributed]" in err and "--executor serial" in err
    assert not (tmp_path / "o").exists()


# ---------------------------------------------------------------------------------------------
# running, resuming, failing (serial executor)


@pytest.mark.slow  # end-to-end sweeps (Ray clusters, trained cells)
def test_serial_sweep_results_and_rerun_does_nothing(tmp_path):
    f = _write(tmp_path, 'seed = [0, 1]\nvariant = ["lb", "lb_constrained"]\n')
    out = tmp_path / "out"
    rc, stdout, err = _cli(["sweep", f, "--out", out, "--executor", "serial"])
    assert rc == 0, err
    sw = load_sweep(f)
    for c in sw.cells:  # the expanded grid is printed
        assert c.id in stdout
    assert "4 cell(s) run, 0 already done, 0 failed" in stdout
    for c in sw.cells:
        d = out / "cells" / c.id
        rec = json.loads((d / "cell.json").read_text())
        assert rec["status"] == "ok" and rec["attempts"] == 1 and rec["values"] == c.values
        assert rec["info"]["host"] and rec["info"]["wall_s"] > 0
        assert {p.name for p in d.iterdir()} == {
            "cell.json",
            "metrics.json",
            "policy.npz",
            "train_log.csv",
            "config.toml",
        }
        m = json.loads((d / "metrics.json").read_text())
        assert set(m) == {"nominal", "sensor_noise"} and set(m["nominal"]) == {"naive", c.variant}
    cells_csv = (out / "cells.csv").read_text().splitlines()
    assert cells_csv[0] == "cell_id,seed,variant,status" and all(r.endswith(",done") for r in cells_csv[1:])
    import csv

    rows = list(csv.DictReader(io.StringIO((out / "results.csv").read_text())))
    assert len(rows) == 4 * 2 * 2  # cells x scenarios x controllers
    for k in (
        "cell_id",
        "seed",
        "variant",
        "scenario",
        "controller",
        "mse",
        "final_mse",
        "state_stability_pct",
        "param_stability_rigorous_pct",
        "paired_vs_naive_gmean_ratio",
        "final_abs_error_psi",
        "mse_per_episode",
        "host",
        "wall_s",
    ):
        assert k in rows[0], k
    lb = [r for r in rows if r["controller"] == "lb" and r["scenario"] == "nominal"]
    assert [r["seed"] for r in lb] == ["0", "1"]
    assert all(float(r["paired_vs_naive_gmean_ratio"]) > 0 for r in lb)
    assert all(r["paired_vs_naive_gmean_ratio"] == "" for r in rows if r["controller"] == "naive")
    md = (out / "summary.md").read_text()
    assert "## `nominal`" in md and "| `lb` | 2 |" in md and "95 % bootstrap CI" in md
    summary = json.loads((out / "summary.json").read_text())
    g = summary["groups"][0]
    assert g["label"] == "lb" and g["seeds"] == [0, 1]
    assert g["scenarios"]["nominal"]["lb"]["mse"]["n"] == 2
    assert g["scenarios"]["nominal"]["naive"]["mse"]["std"] == 0.0  # the same episodes for every seed
    for sc in ("nominal", "sensor_noise"):
        assert (out / "figures" / f"sweep_{sc}.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    before = _files(out)
    rc, stdout, err = _cli(["sweep", f, "--out", out, "--executor", "serial"])
    assert rc == 0 and "0 cell(s) run, 4 already done" in stdout
    assert _files(out) == before  # not a byte, not a modification time


@pytest.mark.slow  # end-to-end sweeps (Ray clusters, trained cells)
def test_edited_sweep_reuses_unchanged_cells(tmp_path):
    out = tmp_path / "out"
    r1 = run_sweep(load_sweep(_write(tmp_path, 'seed = [0, 1]\nvariant = ["lb"]\n')), out, SerialExecutor())
    kept = {i: _files(out / "cells" / i) for i in r1.ran}
    edited = load_sweep(_write(tmp_path, 'seed = [0, 1, 2]\nvariant = ["lb"]\n'))
    r2 = run_sweep(edited, out, SerialExecutor())
    assert sorted(r2.skipped) == sorted(r1.ran) and len(r2.ran) == 1
    assert {i: _files(out / "cells" / i) for i in r1.ran} == kept
    assert json.loads((out / "summary.json").read_text())["groups"][0]["seeds"] == [0, 1, 2]


@pytest.mark.slow  # trains sweep cells end to end
def test_failing_cell_is_retried_recorded_and_rerun(tmp_path, monkeypatch):
    f = _write(tmp_path, 'seed = [0, 1]\nvariant = ["lb"]\n')
    sw = load_sweep(f)
    out = tmp_path / "out"
    real = sweep_executors._run_cell
    calls = {"seed0": 0, "seed1": 0}

    def flaky(spec, info):
        seed = next(iter(spec["configs"].values()))["seed"]
        calls[f"seed{seed}"] += 1
        if seed == 1 or calls["seed0"] == 1:  # seed 0 fails once, seed 1 always
            raise RuntimeError(f"injected failure of seed {seed}")
        return real(spec, info)

    monkeypatch.setattr(sweep_executors, "_run_cell", flaky)
    rc, stdout, err = _cli(["sweep", f, "--out", out, "--executor", "serial", "--max-retries", "1"])
    assert rc == 1 and "1 cell(s) failed" in err
    assert calls == {"seed0": 2, "seed1": 2}
    ok, bad = (json.loads((out / "cells" / c.id / "cell.json").read_text()) for c in sw.cells)
    assert ok["status"] == "ok" and ok["attempts"] == 2
    assert bad["status"] == "failed" and bad["attempts"] == 2 and "injected failure of seed 1" in bad["error"]
    assert "RuntimeError" in bad["traceback"]
    assert "## Failed cells" in (out / "summary.md").read_text()
    assert (out / "cells.csv").read_text().splitlines()[1:] == [
        f"{sw.cells[0].id},0,lb,done",
        f"{sw.cells[1].id},1,lb,failed",
    ]
    kept = _files(out / "cells" / sw.cells[0].id)
    monkeypatch.setattr(sweep_executors, "_run_cell", real)
    r = run_sweep(sw, out, SerialExecutor())  # only the failed cell runs again
    assert r.ran == [sw.cells[1].id] and r.skipped == [sw.cells[0].id] and not r.failed
    assert _files(out / "cells" / sw.cells[0].id) == kept
    assert json.loads((out / "cells" / sw.cells[1].id / "cell.json").read_text())["status"] == "ok"
    assert not [p for p in (out / "cells").iterdir() if p.name.startswith(".")]


@pytest.mark.slow  # trains sweep cells end to end
def test_interrupted_serial_sweep_keeps_finished_cells(tmp_path, monkeypatch):
    sw = load_sweep(_write(tmp_path, 'seed = [0, 1, 2]\nvariant = ["lb"]\n'))
    out = tmp_path / "out"
    real = sweep_executors._run_cell
    n = []

    def interrupt_third(spec, info):
        n.append(1)
        if len(n) == 3:
            raise KeyboardInterrupt
        return real(spec, info)

    monkeypatch.setattr(sweep_executors, "_run_cell", interrupt_third)
    with pytest.raises(KeyboardInterrupt):
        run_sweep(sw, out, SerialExecutor())
    monkeypatch.setattr(sweep_executors, "_run_cell", real)
    r = run_sweep(sw, out, SerialExecutor())
    assert r.skipped == [c.id for c in sw.cells[:2]] and r.ran == [sw.cells[2].id]


# ---------------------------------------------------------------------------------------------
# statistics


def test_bootstrap_ci_known_answers():
    rng = np.random.default_rng(0)
    assert bootstrap_ci([2.5] * 6, rng) == (2.5, 2.5)
    assert all(np.isnan(bootstrap_ci([1.0], rng)))
    # two values: a resampled mean is a, (a+b)/2 or b (1/4, 1/2, 1/4), so the 95 % interval is [a, b]
    assert bootstrap_ci([1.0, 3.0], np.random.default_rng(1)) == (1.0, 3.0)
    x = np.random.default_rng(2).normal(10.0, 1.0, 40)
    lo, hi = bootstrap_ci(x, np.random.default_rng(3))
    se = x.std(ddof=1) / np.sqrt(x.size)
    assert lo < x.mean() < hi and abs((hi - lo) / (2 * 1.96 * se) - 1) < 0.15  # ~ the normal interval
    assert bootstrap_ci(x, np.random.default_rng(3)) == (lo, hi)  # the generator decides
    d = describe([1.0, None, 3.0, float("nan")], np.random.default_rng(0))
    assert (d["n"], d["missing"], d["mean"], d["min"], d["max"]) == (2, 2, 2.0, 1.0, 3.0)
    assert d["std"] == pytest.approx(np.sqrt(2.0)) and (d["ci_lo"], d["ci_hi"]) == (1.0, 3.0)
    one = describe([5.0], np.random.default_rng(0))
    assert one["std"] is None and one["ci_lo"] is None and one["mean"] == 5.0


def test_paired_across_seeds_known_answer():
    p = paired_across_seeds(
        [
            {"gmean_ratio": 0.5, "better_episodes": 3, "episodes": 3},
            {"gmean_ratio": 2.0, "better_episodes": 0, "episodes": 3},
            None,
        ],
        np.random.default_rng(0),
    )
    assert p["gmean_ratio"] == pytest.approx(1.0) and (p["ci_lo"], p["ci_hi"]) == pytest.approx((0.5, 2.0))
    counts = (p["seeds"], p["seeds_better"], p["episodes_better"], p["episodes"], p["missing"])
    assert counts == (2, 1, 3, 6, 1)


# ---------------------------------------------------------------------------------------------
# Ray, for real, on loopback


def _ray_pids(tmp: Path) -> list[int]:
    """The processes of the test cluster: those started with its RAY_TMPDIR."""
    key = f"RAY_TMPDIR={tmp}".encode()
    out = []
    for p in os.listdir("/proc"):
        if p.isdigit():
            try:
                if key in Path(f"/proc/{p}/environ").read_bytes().split(b"\0"):
                    out.append(int(p))
            except OSError:
                continue
    return out


def _bound_addresses(pids) -> list:
    """Local addresses of the TCP listening sockets and the UDP sockets of these processes."""
    inodes = set()
    for pid in pids:
        with contextlib.suppress(OSError):
            for fd in os.listdir(f"/proc/{pid}/fd"):
                with contextlib.suppress(OSError):
                    link = os.readlink(f"/proc/{pid}/fd/{fd}")
                    if link.startswith("socket:["):
                        inodes.add(link[8:-1])
    found = []
    for table in ("tcp", "tcp6", "udp", "udp6"):
        for line in Path(f"/proc/net/{table}").read_text().splitlines()[1:]:
            f = line.split()
            if f[9] not in inodes or (table.startswith("tcp") and f[3] != "0A"):  # 0A: LISTEN
                continue
            raw = bytes.fromhex(f[1].split(":")[0])
            raw = b"".join(raw[i : i + 4][::-1] for i in range(0, len(raw), 4))  # little-endian words
            found.append(ipaddress.ip_address(raw))
    return found


def _loopback(a) -> bool:
    return a.is_loopback or (a.version == 6 and a.ipv4_mapped is not None and a.ipv4_mapped.is_loopback)


@pytest.fixture(scope="module")
def ray_cluster():
    """A two-node Ray cluster (1 CPU each), every process bound to 127.0.0.1."""
    tmp = Path(tempfile.mkdtemp(prefix="uuvpid-rt-", dir="/tmp"))  # short: Ray's socket paths are limited
    env = {"RAY_TMPDIR": str(tmp), "RAY_USAGE_STATS_ENABLED": "0", "RAY_AUTH_TOKEN": secrets.token_hex(32)}
    old = {k: os.environ.get(k) for k in env}
    os.environ.update(env)
    import ray
    from ray.cluster_utils import Cluster

    cluster = Cluster(
        initialize_head=True,
        head_node_args={"num_cpus": 1, "include_dashboard": False, "node_ip_address": "127.0.0.1"},
    )
    try:
        cluster.add_node(num_cpus=1, node_ip_address="127.0.0.1")
        assert cluster.address.startswith("127.0.0.1:"), cluster.address
        yield {"address": cluster.address, "tmp": tmp}
    finally:
        if ray.is_initialized():
            ray.shutdown()
        cluster.shutdown()
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
        shutil.rmtree(tmp, ignore_errors=True)


def _without_compute(m):
    """metrics.json without the measured compute time per step (a wall time), every other entry kept."""
    if isinstance(m, dict):
        return {k: _without_compute(v) for k, v in m.items() if k != "compute"}
    return m


# results.csv columns that differ from run to run: where and how long a cell ran, and the measured
# compute time per step
_RUN_FACTS = {"attempts", "host", "node_id", "wall_s", "train_wall_s", "eval_wall_s"}


def _results_table(path: Path) -> list[list[str]]:
    """results.csv without the columns of `_RUN_FACTS` and the ``compute_step_ms_*`` ones."""
    import csv

    with path.open(newline="") as f:
        rows = list(csv.reader(f))
    keep = [i for i, h in enumerate(rows[0]) if h not in _RUN_FACTS and not h.startswith("compute_step_ms")]
    assert len(keep) < len(rows[0]) and "mse" in [rows[0][i] for i in keep]
    return [[r[i] for i in keep] for r in rows]


def _same_results(a: Path, b: Path, ids) -> None:
    for i in ids:
        for name in ("metrics.json", "policy.npz", "train_log.csv", "config.toml"):
            if name == "train_log.csv":  # its last column is the wall time
                strip = lambda t: [r.rsplit(",", 1)[0] for r in t.splitlines()]  # noqa: E731
                assert strip((a / i / name).read_text()) == strip((b / i / name).read_text())
            elif name == "metrics.json":  # the numbers as written (repr floats), bit for bit
                ma, mb = (json.loads((d / i / name).read_text()) for d in (a, b))
                assert json.dumps(_without_compute(ma)) == json.dumps(_without_compute(mb)), (i, name)
            else:
                assert (a / i / name).read_bytes() == (b / i / name).read_bytes(), (i, name)


@pytest.mark.slow  # end-to-end sweeps (Ray clusters, trained cells)
def test_ray_cluster_two_nodes_bit_identical_to_serial(tmp_path, ray_cluster):
    from uuvpid.study.sweep import RayExecutor

    sw = load_sweep(_write(tmp_path, 'seed = [0, 1]\nvariant = ["lb", "lb_constrained"]\n'))
    r = run_sweep(sw, tmp_path / "ray", RayExecutor(ray_cluster["address"]))
    assert sorted(r.ran) == sorted(c.id for c in sw.cells) and not r.failed
    recs = [json.loads((tmp_path / "ray" / "cells" / c.id / "cell.json").read_text()) for c in sw.cells]
    assert len({rec["info"]["node_id"] for rec in recs}) == 2  # both nodes ran cells
    assert all(rec["info"]["node_ip"] == "127.0.0.1" for rec in recs)
    addrs = _bound_addresses(_ray_pids(ray_cluster["tmp"]))
    assert addrs and all(_loopback(a) for a in addrs), addrs
    s = run_sweep(sw, tmp_path / "serial", SerialExecutor())
    assert sorted(s.ran) == sorted(r.ran)
    _same_results(tmp_path / "ray" / "cells", tmp_path / "serial" / "cells", r.ran)
    assert _results_table(tmp_path / "ray" / "results.csv") == _results_table(
        tmp_path / "serial" / "results.csv"
    )


@pytest.mark.slow  # end-to-end sweeps (Ray clusters, trained cells)
def test_ray_worker_killed_mid_cell_is_retried(tmp_path, ray_cluster):
    from uuvpid.study.sweep import RayExecutor

    # a cell of a few seconds (300 epochs x 25 x 100 steps), so that the kill lands inside it
    base = TINY.replace("epochs = 2", "epochs = 300").replace("steps = 40\nvalid", "steps = 100\nvalid")
    sw = load_sweep(_write(tmp_path, 'seed = [5]\nvariant = ["lb"]\n', base))
    killed = []

    def killer():
        t_end = time.time() + 60
        while time.time() < t_end and not killed:
            for pid in _ray_pids(ray_cluster["tmp"]):
                with contextlib.suppress(OSError):
                    if Path(f"/proc/{pid}/cmdline").read_bytes().startswith(b"ray::run_cell"):
                        time.sleep(0.5)  # well into the cell
                        os.kill(pid, signal.SIGKILL)
                        killed.append(pid)
                        return
            time.sleep(0.02)

    th = threading.Thread(target=killer, daemon=True)
    th.start()
    r = run_sweep(sw, tmp_path / "ray", RayExecutor(ray_cluster["address"]), max_retries=2)
    th.join()
    assert killed, "no worker was seen running the cell"
    rec = json.loads((tmp_path / "ray" / "cells" / sw.cells[0].id / "cell.json").read_text())
    assert rec["status"] == "ok" and rec["attempts"] == 2 and r.retries == 1
    assert rec["info"]["pid"] != killed[0]
    run_sweep(sw, tmp_path / "serial", SerialExecutor(), write_results=False)
    _same_results(tmp_path / "ray" / "cells", tmp_path / "serial" / "cells", [sw.cells[0].id])


@pytest.mark.slow  # end-to-end sweeps (Ray clusters, trained cells)
def test_ray_rerun_after_killed_driver_recomputes_nothing_finished(tmp_path, ray_cluster):
    from uuvpid.study.sweep import RayExecutor

    base = TINY.replace("epochs = 2", "epochs = 15").replace("steps = 40\nvalid", "steps = 100\nvalid")
    f = _write(tmp_path, 'seed = [0, 1, 2]\nvariant = ["lb", "lb_constrained"]\n', base)
    out = tmp_path / "out"
    cmd = [
        sys.executable,
        "-m",
        "uuvpid",
        "sweep",
        str(f),
        "--out",
        str(out),
        "--address",
        ray_cluster["address"],
        "--quiet",
    ]
    driver = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=dict(os.environ))
    try:
        t_end = time.time() + 90
        done: list = []
        while time.time() < t_end and not done and driver.poll() is None:
            done = (
                [p.name for p in (out / "cells").glob("*") if not p.name.startswith(".")]
                if (out / "cells").is_dir()
                else []
            )
            time.sleep(0.02)
        driver.send_signal(signal.SIGKILL)  # the driver dies at once, nothing tidied up
        driver.wait(30)
    finally:
        if driver.poll() is None:
            driver.kill()
    assert done, f"no cell finished before the driver was killed: {driver.stderr.read().decode()[-500:]}"
    finished = [p.name for p in (out / "cells").iterdir() if not p.name.startswith(".")]
    kept = {i: _files(out / "cells" / i) for i in finished}
    sw = load_sweep(f)
    assert len(finished) < len(sw.cells), "the driver finished every cell before it was killed"
    r = run_sweep(sw, out, RayExecutor(ray_cluster["address"]))
    assert sorted(r.skipped) == sorted(finished) and not set(r.ran) & set(finished) and not r.failed
    assert sorted(r.ran + r.skipped) == sorted(c.id for c in sw.cells)
    assert {i: _files(out / "cells" / i) for i in finished} == kept
    assert not [p for p in (out / "cells").iterdir() if p.name.startswith(".")]


@pytest.mark.slow  # end-to-end sweeps (Ray clusters, trained cells)
def test_example_sweep_on_a_local_ray_instance_then_rerun_does_nothing(tmp_path):
    """The issue's must-show: `uuvpid sweep quick-sweep.toml --out DIR` with Ray's defaults
    (a local instance started and stopped by the command), in a fresh process; then again."""
    f = tmp_path / "quick-sweep.toml"
    f.write_text(ISSUE_EXAMPLE)
    out = tmp_path / "DIR"
    env = {k: v for k, v in os.environ.items() if not k.startswith("RAY_")}
    home_ray = Path.home() / ".ray"
    had_home_ray = home_ray.exists()
    cmd = [sys.executable, "-m", "uuvpid", "sweep", str(f), "--out", str(out)]
    p = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=300)
    assert p.returncode == 0, p.stderr[-2000:]
    assert "a local Ray instance: 1 node(s)" in p.stdout
    assert "4 cell(s) run, 0 already done, 0 failed" in p.stdout
    assert (out / "results.csv").is_file() and (out / "summary.md").is_file()
    assert had_home_ray or not home_ray.exists()  # Ray left the user's home alone
    before = _files(out)
    p = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=300)
    assert p.returncode == 0, p.stderr[-2000:]
    assert "0 cell(s) run, 4 already done, 0 failed" in p.stdout
    assert _files(out) == before


def test_residual_cell_trains_its_base_and_the_grid_reaches_both(tmp_path):
    text = """preset = "tuned"
[config.train]
steps = 40
[evaluate]
scenarios = ["nominal"]
episodes = 2
steps = 40
[grid]
variant = ["residual_certified"]
"train.epochs" = [2]
"train.validation_episodes" = [2]
"train.episodes_per_candidate" = [2]
"""
    f = tmp_path / "res.toml"
    f.write_text(text)
    sw = load_sweep(f)
    assert [c.train.epochs for c in sw.cells[0].configs.values()] == [2, 2]  # over the preset's 150 / 120
    r = run_sweep(sw, tmp_path / "out", SerialExecutor())
    d = tmp_path / "out" / "cells" / r.ran[0]
    assert (d / "base" / "constant_certified" / "policy.npz").is_file() and (d / "policy.npz").is_file()
    m = json.loads((d / "metrics.json").read_text())
    assert set(m["nominal"]) == {"naive", "residual_certified"}


def test_make_sweep_is_what_the_seed_study_needs(tmp_path):
    """`uuvpid seeds` as a sweep: the training seeds x the base's trained variants, the extra
    controllers of its evaluation, and its per-seed layout (docs/sweeps.md §8)."""
    from uuvpid.config import load_config
    from uuvpid.study.seeds import summarize_seeds
    from uuvpid.study.sweep_stats import metrics_by_seed

    cfg = load_config(
        "quick",
        {
            "train": {"epochs": 2, "steps": 40, "validation_episodes": 2},
            "evaluate": {"episodes": 2, "steps": 40},
        },
    )
    sw = make_sweep(
        cfg, {"seed": [0, 1]}, scenarios=["nominal"], controllers=["naive_alpha_paper", "lb_deterministic"]
    )
    assert [c.values for c in sw.cells] == [
        {"seed": s, "variant": v} for s in (0, 1) for v in ("lb", "lb_constrained")
    ]
    assert sw.evaluation_seed == cfg.seed
    assert sw.cells[0].config.evaluate.controllers == ("naive", "lb", "naive_alpha_paper", "lb_deterministic")
    assert sw.cells[1].config.evaluate.controllers == ("naive", "lb_constrained", "naive_alpha_paper")
    run_sweep(sw, tmp_path / "out", SerialExecutor())
    per_seed = metrics_by_seed(sw, sweep_mod.CellStore(tmp_path / "out"))
    assert set(per_seed) == {"0", "1"}
    assert set(per_seed["0"]["nominal"]) == {
        "naive",
        "lb",
        "lb_constrained",
        "naive_alpha_paper",
        "lb_deterministic",
    }

    def measured(m: dict) -> dict:  # every entry but the compute time per step (a wall time)
        return {k: v for k, v in m.items() if k != "compute"}

    assert measured(per_seed["0"]["nominal"]["naive"]) == measured(per_seed["1"]["nominal"]["naive"])
    summary = summarize_seeds(per_seed)
    assert summary["nominal"]["lb"]["mse"]["n"] == 2 and summary["nominal"]["naive"]["mse"]["std"] == 0.0
    md = (tmp_path / "out" / "summary.md").read_text()
    assert "| `lb`: `lb_deterministic` |" in md
    with pytest.raises(ValueError, match="evaluate.controllers: 'tuned'"):
        make_sweep(cfg, {}, controllers=["tuned"])
