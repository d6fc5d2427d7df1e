"""File safety around the commands (docs/file_safety.md): the one writer, path messages, locks,
bounded work, the fail-safe runtime and the kernel cache.

The command-line cases follow the bad-input rules (tests/test_bad_input.py): exit code 2, one
line on stderr naming the option or file, no traceback, nothing changed on disk.
"""

from __future__ import annotations

import json
import math
import os
import signal
import stat
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from uuvpid import fileio
from uuvpid.cli import main
from uuvpid.config import load_config
from uuvpid.fileio import (
    LOCK_NAME,
    PathError,
    atomic_output,
    atomic_write_bytes,
    atomic_write_text,
    check_out_file,
    remove_stale_temporaries,
)
from uuvpid.locks import LockedError, RunLock, check_unlocked

ROOT = Path(__file__).resolve().parents[1]
IS_ROOT = hasattr(os, "geteuid") and os.geteuid() == 0


# ---------------------------------------------------------------------------------------------
# helpers


def _state(root: Path) -> dict:
    """{relative path: (is dir, size, mtime, mode)} of everything under root, and root's own."""
    out = {".": (True, 0, root.stat().st_mtime_ns, stat.S_IMODE(root.stat().st_mode))}
    for p in sorted(root.rglob("*")):
        s = p.lstat()
        out[str(p.relative_to(root))] = (p.is_dir(), s.st_size, s.st_mtime_ns, stat.S_IMODE(s.st_mode))
    return out


def _bad(capsys, root: Path, argv, *needles) -> str:
    before = _state(root)
    rc = main([str(a) for a in argv] + ["--quiet"])
    out, err = capsys.readouterr()
    assert rc == 2, (rc, out, err)
    assert "Traceback" not in out + err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, err
    assert lines[0].startswith(f"uuvpid {argv[0]}: error: "), lines[0]
    for n in needles:
        assert n in lines[0], (n, lines[0])
    assert _state(root) == before, "the refused command changed files on disk"
    return lines[0]


@pytest.fixture
def umask():
    old = os.umask(0o022)
    os.umask(old)

    def set_(mask):
        os.umask(mask)

    yield set_
    os.umask(old)


@pytest.fixture(scope="module")
def evaluated(tmp_path_factory):
    """An evaluated run of the naive PID (2 episodes of 20 steps), made once."""
    from uuvpid.study.evaluate import evaluate

    root = tmp_path_factory.mktemp("fs")
    cfg = load_config("quick", {"evaluate": {"episodes": 2, "steps": 20, "floor": False}})
    evaluate(cfg, {}, root / "ev", controllers=["naive"], scenarios=["nominal"])
    return root / "ev"


@pytest.fixture
def work(tmp_path, monkeypatch, evaluated):
    import shutil

    shutil.copytree(evaluated, tmp_path / "ev")
    monkeypatch.chdir(tmp_path)
    return tmp_path


# ---------------------------------------------------------------------------------------------
# 1. the one writer: modes, symlinks, temporaries, no replacement without overwrite


@pytest.mark.parametrize("mask", [0o022, 0o077, 0o002, 0o027])
def test_new_files_get_the_mode_open_gives(tmp_path, umask, mask):
    umask(mask)
    with open(tmp_path / "ref", "w"):
        pass
    want = stat.S_IMODE((tmp_path / "ref").stat().st_mode)
    assert want == 0o666 & ~mask
    for name, write in (
        ("a.txt", lambda p: atomic_write_text(p, "x")),
        ("b.npz", lambda p: fileio.atomic_savez(p, a=np.zeros(2))),
        ("c.bin", lambda p: atomic_write_bytes(p, b"x")),
        ("d.log", lambda p: fileio.append_text(p, "x\n")),
    ):
        write(tmp_path / name)
        assert stat.S_IMODE((tmp_path / name).stat().st_mode) == want, name


def test_output_tool_temporary_gets_the_same_mode(tmp_path, umask):
    umask(0o022)
    with atomic_output(tmp_path / "a.gif") as tmp:
        assert tmp.name.endswith(".gif") and tmp.parent == tmp_path
        tmp.write_bytes(b"GIF89a")
    assert stat.S_IMODE((tmp_path / "a.gif").stat().st_mode) == 0o644
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.gif"]


@pytest.mark.parametrize("mode", [0o644, 0o640, 0o600, 0o664, 0o444])
def test_replacing_a_file_keeps_its_mode(tmp_path, umask, mode):
    umask(0o077)
    p = tmp_path / "f.json"
    p.write_text("old")
    p.chmod(mode)
    atomic_write_text(p, "new")
    assert p.read_text() == "new"
    assert stat.S_IMODE(p.stat().st_mode) == mode


def test_writes_go_through_symlinks(tmp_path):
    target = tmp_path / "real" / "bundle.json"
    target.parent.mkdir()
    target.write_text("old")
    target.chmod(0o644)
    link = tmp_path / "link.json"
    link.symlink_to(target)
    chain = tmp_path / "chain.json"
    chain.symlink_to(link)
    atomic_write_text(chain, "new")
    assert chain.is_symlink() and link.is_symlink()
    assert target.read_text() == "new" and stat.S_IMODE(target.stat().st_mode) == 0o644
    assert sorted(p.name for p in target.parent.iterdir()) == ["bundle.json"]
    dangling = tmp_path / "dangling.json"
    dangling.symlink_to(tmp_path / "real" / "new.json")
    atomic_write_text(dangling, "created")
    assert dangling.is_symlink() and (tmp_path / "real" / "new.json").read_text() == "created"
    loop = tmp_path / "loop"
    loop.symlink_to(tmp_path / "loop2")
    (tmp_path / "loop2").symlink_to(loop)
    with pytest.raises(PathError, match="symbolic links"):
        atomic_write_text(loop, "x")


def test_no_replacement_without_overwrite_even_in_a_race(tmp_path):
    p = tmp_path / "out.txt"
    p.write_text("mine")
    with pytest.raises(PathError, match="already exists"):
        atomic_write_text(p, "theirs", overwrite=False)
    assert p.read_text() == "mine"
    q = tmp_path / "race.txt"
    with pytest.raises(PathError, match="already exists"):
        with fileio._atomic_file(q, overwrite=False) as f:
            f.write(b"late")
            q.write_text("someone else's")  # appears while the content is made
    assert q.read_text() == "someone else's"
    assert sorted(x.name for x in tmp_path.iterdir()) == ["out.txt", "race.txt"]


def _dead_pid() -> int:
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


def test_stale_temporaries_of_the_same_target_are_removed(tmp_path):
    target = tmp_path / "metrics.json"
    dead = _dead_pid()
    stale = [
        tmp_path / f".metrics.json.{dead}.0123abcd.tmp",
        tmp_path / f".metrics.json.{dead}.0123abce.tmp.gif",
        tmp_path / ".metrics.json.k3j_9zQa.tmp",  # the former mkstemp name
    ]
    for s in stale:
        s.write_bytes(b"partial")
    old = time.time() - 3600
    os.utime(stale[2], (old, old))
    live = tmp_path / f".metrics.json.{os.getpid()}.0123abcf.tmp"  # a writer still running
    other = tmp_path / f".other.json.{dead}.0123abcd.tmp"  # another target's
    for s in (live, other):
        s.write_bytes(b"x")
    atomic_write_text(target, "{}")
    names = sorted(p.name for p in tmp_path.iterdir())
    assert names == sorted(["metrics.json", live.name, other.name])
    assert remove_stale_temporaries(tmp_path / "other.json") == [other]


def test_a_device_is_never_replaced(tmp_path):
    with pytest.raises(PathError, match="regular file"):
        check_out_file("/dev/null", "--out", overwrite=True)


# ---------------------------------------------------------------------------------------------
# 2. --overwrite on every command that writes a user-named file


def test_export_refuses_to_replace_and_writes_through_a_link_with_overwrite(work, capsys):
    target = work / "deploy" / "controller.json"
    target.parent.mkdir()
    target.write_text("{}")
    target.chmod(0o644)
    link = work / "controller.json"
    link.symlink_to(target)
    _bad(capsys, work, ["export", "naive", "--out", link], "--out", "already exists", "--overwrite")
    assert main(["export", "naive", "--out", str(link), "--overwrite", "--quiet"]) == 0
    assert link.is_symlink() and json.loads(target.read_text())["format"] == "uuvpid-controller"
    assert stat.S_IMODE(target.stat().st_mode) == 0o644
    assert sorted(p.name for p in target.parent.iterdir()) == ["controller.json"]


def test_simulate_and_animate_refuse_to_replace(work, capsys):
    (work / "traj.npz").write_bytes(b"keep")
    _bad(capsys, work, ["simulate", "--steps", "3", "--out", work / "traj"], "--out", "already exists")
    (work / "a.gif").write_bytes(b"keep")
    argv = ["animate", work / "ev", "--controller", "naive", "--scenario", "nominal", "--out", work / "a.gif"]
    _bad(capsys, work, argv, "--out", "already exists", "--overwrite")
    assert (work / "a.gif").read_bytes() == b"keep"


@pytest.mark.slow  # cold compiles in subprocesses / a whole animation
def test_animate_with_overwrite_replaces_and_leaves_no_temporary(work, capsys):
    (work / "a.gif").write_bytes(b"old")
    (work / "a.gif").chmod(0o640)
    argv = ["animate", str(work / "ev"), "--controller", "naive", "--scenario", "nominal"]
    assert main([*argv, "--out", str(work / "a.gif"), "--steps", "4", "--overwrite", "--quiet"]) == 0
    assert (work / "a.gif").read_bytes()[:3] == b"GIF"
    assert stat.S_IMODE((work / "a.gif").stat().st_mode) == 0o640
    assert not [p for p in work.iterdir() if p.name.startswith(".")]


def test_plot_refuses_to_redraw_without_overwrite(work, capsys):
    assert main(["plot", str(work / "ev"), "--quiet"]) == 0
    _bad(capsys, work, ["plot", work / "ev"], "already exists", "--overwrite")
    assert main(["plot", str(work / "ev"), "--overwrite", "--quiet"]) == 0


# ---------------------------------------------------------------------------------------------
# 3. path arguments: one line naming the option


def _read_only(monkeypatch, folder: Path) -> None:
    """Make ``folder`` read-only: chmod, and (as root, whom modes do not stop) os.access too."""
    folder.chmod(0o555)
    if IS_ROOT:
        real = os.access

        def access(path, mode, *a, **k):
            if Path(path).resolve() == folder.resolve() and mode & os.W_OK:
                return False
            return real(path, mode, *a, **k)

        monkeypatch.setattr(os, "access", access)


@pytest.mark.parametrize(
    "argv",
    [
        ["evaluate", "--controllers", "naive", "--out", "{p}"],
        ["reproduce", "--quick", "--out", "{p}"],
        ["train", "--out", "{p}"],
        ["seeds", "--out", "{p}"],
        ["sweep", str(ROOT / "examples" / "quick-sweep.toml"), "--executor", "serial", "--out", "{p}"],
    ],
    ids=lambda a: a[0],
)
@pytest.mark.parametrize("where", ["root", "file", "under_a_file", "read_only", "read_only_parent"])
def test_output_directories_are_checked_naming_the_option(work, capsys, monkeypatch, argv, where):
    (work / "f.txt").write_text("x")
    ro = work / "ro"
    ro.mkdir()
    (ro / "old").write_text("x")
    p, need = {
        "root": ("/", "root"),
        "file": (work / "f.txt", "not a directory"),
        "under_a_file": (work / "f.txt" / "run", "not a directory"),
        "read_only": (ro, "not writable"),
        "read_only_parent": (ro / "new", "not writable"),
    }[where]
    if where.startswith("read_only"):
        _read_only(monkeypatch, ro)
    extra = ["--overwrite"] if where == "read_only" and argv[0] != "sweep" else []
    try:
        _bad(capsys, work, [a.replace("{p}", str(p)) for a in argv] + extra, "--out", need)
    finally:
        ro.chmod(0o755)


@pytest.mark.parametrize(
    "argv",
    [
        ["simulate", "--steps", "3", "--out", "{p}"],
        ["export", "naive", "--out", "{p}"],
        ["animate", "ev", "--controller", "naive", "--scenario", "nominal", "--out", "{p}"],
    ],
    ids=lambda a: a[0],
)
@pytest.mark.parametrize("where", ["root", "dir", "missing_folder", "under_a_file", "read_only", "empty"])
def test_output_files_are_checked_naming_the_option(work, capsys, monkeypatch, argv, where):
    (work / "f.txt").write_text("x")
    (work / "d").mkdir()
    ro = work / "ro"
    ro.mkdir()
    suffix = ".gif" if argv[0] == "animate" else ".npz" if argv[0] == "simulate" else ".json"
    p, need = {
        "root": ("/", "--out"),
        "dir": (work / "d", "directory"),
        "missing_folder": (work / "nowhere" / f"x{suffix}", "does not exist"),
        "under_a_file": (work / "f.txt" / f"x{suffix}", "not a folder"),
        "read_only": (ro / f"x{suffix}", "not writable"),
        "empty": ("", "--out"),
    }[where]
    if where == "dir" and argv[0] == "animate":
        p, need = work / "d.gif", "directory"
        (work / "d.gif").mkdir()
    if where == "read_only":
        _read_only(monkeypatch, ro)
    try:
        _bad(capsys, work, [a.replace("{p}", str(p)) for a in argv], "--out", need)
    finally:
        ro.chmod(0o755)


@pytest.mark.parametrize(
    "argv,need",
    [
        (["plot", "{f}"], "RUN_DIR"),
        (["plot", "/"], "/"),
        (["animate", "{f}", "--controller", "naive", "--scenario", "nominal", "--out", "x.gif"], "RUN_DIR"),
        (["train", "--out", "{f}", "--resume"], "--out"),
    ],
)
def test_input_directories_name_the_argument(work, capsys, argv, need):
    (work / "f.txt").write_text("x")
    _bad(capsys, work, [a.replace("{f}", str(work / "f.txt")) for a in argv], need)


def test_plot_of_a_read_only_run_names_it(work, capsys, monkeypatch):
    _read_only(monkeypatch, work / "ev")
    try:
        _bad(capsys, work, ["plot", work / "ev"], "RUN_DIR", "not writable")
    finally:
        (work / "ev").chmod(0o755)


# ---------------------------------------------------------------------------------------------
# 4. locks


_HOLDER = """
import sys, time
from uuvpid.locks import RunLock
with RunLock(sys.argv[1], "uuvpid train"):
    print("locked", flush=True)
    time.sleep(600)
"""


@pytest.fixture
def holder():
    procs = []

    def start(directory: Path) -> subprocess.Popen:
        p = subprocess.Popen(
            [sys.executable, "-c", _HOLDER, str(directory)], stdout=subprocess.PIPE, text=True
        )
        assert p.stdout is not None and p.stdout.readline().strip() == "locked"
        procs.append(p)
        return p

    yield start
    for p in procs:
        if p.poll() is None:
            p.kill()
            p.wait()


def test_a_directory_in_use_is_refused_naming_the_other_process(work, capsys, holder):
    run = work / "run"
    run.mkdir()
    (run / "checkpoint.npz").write_bytes(b"x")
    p = holder(run)
    pid = f"pid {p.pid}"
    _bad(capsys, work, ["train", "--out", run, "--resume"], str(run), pid, "uuvpid train")
    _bad(capsys, work, ["train", "--out", run, "--overwrite"], pid)
    _bad(capsys, work, ["evaluate", "--controllers", "naive", "--out", run, "--overwrite"], pid)
    _bad(capsys, work, ["reproduce", "--quick", "--out", run, "--overwrite"], pid)
    sweep = ["sweep", ROOT / "examples" / "quick-sweep.toml", "--executor", "serial", "--out", run]
    _bad(capsys, work, sweep, pid)
    with pytest.raises(LockedError, match=pid):
        with RunLock(run):
            pass


def test_a_lock_left_by_a_killed_process_is_stale(work, holder):
    run = work / "run"
    p = holder(run)
    with pytest.raises(LockedError):
        check_unlocked(run)
    os.kill(p.pid, signal.SIGKILL)
    p.wait()
    assert (run / LOCK_NAME).exists()  # left behind by the SIGKILL
    check_unlocked(run)  # but nobody holds it
    with RunLock(run, "uuvpid evaluate"):
        info = json.loads((run / LOCK_NAME).read_text())
        assert info["pid"] == os.getpid() and info["command"] == "uuvpid evaluate"
    assert not (run / LOCK_NAME).exists()


def test_a_lock_removes_only_what_it_created(tmp_path):
    d = tmp_path / "a" / "b"
    with RunLock(d):
        assert (d / LOCK_NAME).is_file()
    assert not (tmp_path / "a").exists()
    d.mkdir(parents=True)
    (d / "keep").write_text("x")
    with RunLock(d):
        pass
    assert sorted(p.name for p in d.iterdir()) == ["keep"]


# ---------------------------------------------------------------------------------------------
# 5. bounded work: huge grids, per-epoch I/O


def test_a_huge_grid_is_refused_at_once_with_its_count(work, capsys):
    from uuvpid.study.sweep import MAX_CELLS

    seeds = ", ".join(str(i) for i in range(2000))
    pops = ", ".join(str(i) for i in range(4, 2004))
    f = work / "huge.toml"
    f.write_text(f'preset = "quick"\n[grid]\nvariant = ["lb"]\nseed = [{seeds}]\ncem.popsize = [{pops}]\n')
    t0 = time.perf_counter()
    line = _bad(capsys, work, ["sweep", f, "--executor", "serial", "--out", work / "sw"], "4,000,000 cells")
    assert time.perf_counter() - t0 < 5.0
    assert f"{MAX_CELLS:,}" in line


def test_the_cell_count_comes_from_the_axes_without_resolving(monkeypatch):
    from uuvpid.study import sweep as sw
    from uuvpid.study import sweep_spec

    def boom(*a, **k):
        raise AssertionError("a cell was resolved")

    monkeypatch.setattr(sweep_spec, "_resolve", boom)
    base = load_config("quick")
    grid = {"seed": list(range(101)), "cem.popsize": list(range(4, 104))}  # x the base's variants
    with pytest.raises(ValueError, match="cells"):
        sw.make_sweep(base, grid)
    assert sw.grid_size(grid, base) == 101 * 100 * max(1, len(base.trained_variants()))


def _bookkeeping(tmp_path: Path, epochs: int) -> tuple[float, int]:
    """Seconds per epoch of the log append and checkpoint write after ``epochs`` epochs of CEM on
    the 2918 weights, and the checkpoint's size."""
    from uuvpid.learning import train as tr
    from uuvpid.learning.optim import make_optimizer

    cfg = load_config("quick")
    opt = make_optimizer("cem", 2918, cfg.cem, np.random.default_rng(0), None)
    rows = []
    for e in range(1, epochs + 1):  # the optimiser's own history grows with the epochs
        opt._hist_min_cost.append(1.0)
        opt._hist_elite_mean_cost.append(1.0)
        rows.append(dict(zip(tr.LOG_COLUMNS, (e, 1.0, 1.0, 1.0, None, 0.1 * e))))
    d = tmp_path / f"e{epochs}"
    d.mkdir()
    tr._write_log(d / "train_log.csv", rows[:-5])
    t0 = time.perf_counter()
    for r in rows[-5:]:
        tr._append_log(d / "train_log.csv", r)
        tr._save_checkpoint(d / "checkpoint.npz", opt, "key", r["wall_s"], rows[: r["epoch"]], (1.0, None, 0))
    return (time.perf_counter() - t0) / 5, (d / "checkpoint.npz").stat().st_size


def test_per_epoch_io_does_not_grow_with_the_epochs(tmp_path):
    (t20, s20), (t20k, s20k) = _bookkeeping(tmp_path, 20), _bookkeeping(tmp_path, 20_000)
    assert abs(s20k - s20) < 64  # the same arrays; only the digits of the epoch count differ
    assert t20k < 3 * t20 + 0.1, (t20, t20k)


def test_resume_reads_the_log_and_drops_a_torn_or_extra_line(tmp_path):
    from uuvpid.learning.train import train

    cfg = load_config("quick", {"train": {"epochs": 3, "validation_episodes": 2, "steps": 20}})
    full = train(cfg, "lb", tmp_path / "full")
    train(cfg, "lb", tmp_path / "cut", stop_after=2)
    log = tmp_path / "cut" / "train_log.csv"
    with open(log, "a") as f:  # an extra epoch appended before a checkpoint that never came, torn
        f.write("3,1.0,1.0,1.0,,9.0\n4,1.0,1.")
    res = train(cfg, "lb", tmp_path / "cut", resume=True)
    assert [r["best_cost"] for r in res.log] == [r["best_cost"] for r in full.log]
    np.testing.assert_array_equal(res.policy.weights, full.policy.weights)
    assert len(log.read_text().splitlines()) == 4


# ---------------------------------------------------------------------------------------------
# 6. the runtime fails safe


@pytest.fixture(scope="module")
def controllers():
    from uuvpid.control.controllers import LBPolicy, LyapunovPID
    from uuvpid.control.lyapunov import make_P
    from uuvpid.control.policy import N_WEIGHTS
    from uuvpid.interop.export import bundle_from_controller
    from uuvpid.interop.runtime import Controller

    w = np.random.default_rng(0).standard_normal(N_WEIGHTS) * 0.3
    pol = LBPolicy(w, make_P("uniform", 3, 1e3), deterministic=False)
    return {
        "naive": Controller(bundle_from_controller(LyapunovPID.naive(), "rexrov2")),
        "policy": Controller(bundle_from_controller(pol, "rexrov2")),
    }


_floats = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([1e305, -1e305, 1e4, 1e3, 1.5707, -1.5708, 1e-300, 0.0]),
    st.floats(-20, 20),
)


def _vec(n):
    return st.one_of(
        st.lists(_floats, min_size=n, max_size=n),
        st.lists(st.floats(-5, 5), min_size=n, max_size=n),
        st.lists(st.floats(-5, 5), min_size=0, max_size=n + 2),
    )


@settings(max_examples=300, deadline=None, suppress_health_check=list(HealthCheck))
@given(
    kind=st.sampled_from(["naive", "policy"]),
    eta=_vec(6),
    nu=_vec(6),
    eta_d=st.one_of(st.none(), _vec(6)),
    xi=st.one_of(st.none(), _vec(19)),
    dt=st.one_of(st.none(), _floats),
)
def test_hostile_inputs_give_bounded_forces_or_a_named_error(controllers, kind, eta, nu, eta_d, xi, dt):
    c = controllers[kind]
    c.reset()
    c.step(np.zeros(6), np.zeros(6))
    before = (c.integral.copy(), c.last_forces.copy())
    try:
        f, info = c.step(eta, nu, eta_d=eta_d, xi=xi, dt=dt)
    except ValueError as exc:
        msg = str(exc)
        assert any(n in msg for n in ("eta", "nu", "eta_d", "xi", "dt")), msg
        np.testing.assert_array_equal(c.integral, before[0])
        np.testing.assert_array_equal(c.last_forces, before[1])
        return
    assert f.shape == (c.n_thrusters,) and np.all(np.isfinite(f))
    assert np.all(f <= c.f_max) and np.all(f >= -c.f_max_reverse)
    assert np.all(np.isfinite(info["tau"])) and np.all(np.isfinite(c.integral))


@pytest.mark.parametrize(
    "kw,name",
    [
        ({"nu": [0, 0, 0, 1e305, 0, 0]}, "nu[3]"),
        ({"eta": [0, 0, 0, 0, math.pi / 2, 0]}, "eta[4]"),
        ({"eta": [1e5, 0, 0, 0, 0, 0]}, "eta[0]"),
        ({"eta_d": [0, 0, 0, 0, 0, math.nan]}, "eta_d[5]"),
        ({"xi": [math.nan] * 19}, "xi[0]"),
        ({"xi": np.zeros(18)}, "xi"),
        ({"xi": np.zeros((19, 1))}, "xi"),
        ({"xi": [0.0] * 18 + [1e6]}, "xi[18]"),
        ({"dt": 0.0}, "dt"),
        ({"dt": -0.05}, "dt"),
        ({"dt": math.inf}, "dt"),
        ({"dt": 10.0}, "dt"),
        ({"dt": "0.05"}, "dt"),
        ({"eta": ["a"] * 6}, "eta"),
        ({"eta": [1j] * 6}, "eta"),
        ({"nu": None}, "nu"),
    ],
)
def test_each_bad_input_is_named_and_changes_nothing(controllers, kw, name):
    c = controllers["policy"]
    c.reset()
    c.step(np.full(6, 0.1), np.zeros(6))
    integral = c.integral.copy()
    args = {"eta": np.full(6, 0.1), "nu": np.zeros(6), **kw}
    with pytest.raises(ValueError) as e:
        c.step(args.pop("eta"), args.pop("nu"), **args)
    assert str(e.value).startswith(name), str(e.value)
    np.testing.assert_array_equal(c.integral, integral)


def _tampered(bundle: dict, edit) -> dict:
    import copy

    from uuvpid.interop.runtime import bundle_hash

    b = copy.deepcopy(bundle)
    edit(b)
    b["sha256"] = bundle_hash(b) if all(math.isfinite(x) for x in _numbers(b)) else b["sha256"]
    return b


def _numbers(x):
    if isinstance(x, float):
        yield x
    elif isinstance(x, dict):
        for v in x.values():
            yield from _numbers(v)
    elif isinstance(x, list):
        for v in x:
            yield from _numbers(v)


@pytest.mark.parametrize(
    "edit,names",
    [
        (lambda b: b["gain_map"].__setitem__("P", [[1.0] * 6] * 6), ["gain_map.P", "singular"]),
        (lambda b: b["gain_map"]["P"].__setitem__(5, [0.0] * 6), ["gain_map.P"]),
        (lambda b: b["model"].__setitem__("M", [[0.0] * 6] * 6), ["model.M"]),
        (lambda b: b["model"]["allocation_pinv"][0].__setitem__(0, 1e3), ["model.allocation_pinv"]),
        (lambda b: b["model"]["max_thrust"].__setitem__(2, math.nan), ["model.max_thrust[2]"]),
        (lambda b: b["setpoint"].__setitem__("eta_d", [0, 0, 0, 0, 2.0, 0]), ["setpoint.eta_d[4]"]),
        (
            lambda b: (
                b["gain_map"].__setitem__("P", [[1.0] * 6] * 6),
                b["model"].__setitem__("M", [[0.0] * 6] * 6),
            ),
            ["gain_map.P", "model.M"],
        ),
    ],
)
def test_bundle_loading_names_every_bad_field(controllers, edit, names):
    from uuvpid.interop.runtime import Controller

    b = _tampered(controllers["policy"].bundle, edit)
    with pytest.raises(ValueError) as e:
        Controller(b)
    for n in names:
        assert n in str(e.value), str(e.value)


def test_runtime_bounds_are_the_simulators():
    from uuvpid.control import closed_loop as cl
    from uuvpid.interop import runtime as rt

    assert (rt.POSITION_MAX, rt.VELOCITY_MAX, rt.PITCH_MAX, rt.ANGLE_MAX) == (
        cl.POSITION_MAX,
        cl.VELOCITY_MAX,
        cl.PITCH_MAX,
        cl.ANGLE_MAX,
    )


def test_onnx_outputs_are_finite_and_flag_hostile_inputs(tmp_path):
    pytest.importorskip("onnx")
    ort = pytest.importorskip("onnxruntime")
    from uuvpid.control.controllers import LBPolicy
    from uuvpid.control.lyapunov import make_P
    from uuvpid.control.policy import N_WEIGHTS
    from uuvpid.interop.export import ONNX_X_MAX, export_onnx

    pol = LBPolicy(np.random.default_rng(1).standard_normal(N_WEIGHTS), make_P("uniform", 3, 1e3))
    path = export_onnx(pol, tmp_path / "p.onnx", bundle_sha256="0" * 64, dtype="float64")
    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    x = np.zeros((5, 18))
    x[1, 3], x[2, 7], x[3, 0], x[4, 17] = np.nan, np.inf, 1e305, -2 * ONNX_X_MAX
    mu, sigma, ok = sess.run(["mu", "sigma", "x_ok"], {"x": x})
    assert np.all(np.isfinite(mu)) and np.all(np.isfinite(sigma))
    assert ok.tolist() == [True, False, False, False, False]


# ---------------------------------------------------------------------------------------------
# 7. kernel caches that cannot break the tool

_KERNEL = """
from uuvpid._jit import njit

@njit
def f(x):
    return x + 1.5

print(f(1.0))
"""


def _run_kernel(tmp_path: Path, env: dict) -> subprocess.CompletedProcess:
    (tmp_path / "kmod.py").write_text(_KERNEL)
    e = dict(os.environ, **env)
    return subprocess.run(
        [sys.executable, str(tmp_path / "kmod.py")], capture_output=True, text=True, env=e, timeout=300
    )


def _damage_and_run(tmp_path: Path, env: dict, which: str, damage: str) -> None:
    (f,) = [p for p in (tmp_path / "cache").rglob(f"*.{which}") if "kmod" in p.name]
    data = f.read_bytes()
    f.write_bytes({"truncated": data[: len(data) // 3], "empty": b"", "garbage": os.urandom(400)}[damage])
    r = _run_kernel(tmp_path, env)
    assert r.returncode == 0 and r.stdout.strip() == "2.5", r.stderr
    lines = r.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("uuvpid: warning: a damaged kernel cache entry"), lines
    assert "NUMBA_CACHE_DIR" in lines[0] and "Traceback" not in r.stderr


def _cache_cases(tmp_path: Path, cases) -> None:
    env = {"NUMBA_CACHE_DIR": str(tmp_path / "cache")}
    r = _run_kernel(tmp_path, env)
    assert r.returncode == 0 and r.stdout.strip() == "2.5" and not r.stderr, r.stderr
    for which, damage in cases:  # each damage is recompiled and the entry replaced
        _damage_and_run(tmp_path, env, which, damage)
    r = _run_kernel(tmp_path, env)  # recompiled and saved: silent again
    assert r.returncode == 0 and r.stdout.strip() == "2.5" and not r.stderr, r.stderr


@pytest.mark.slow  # cold compiles in subprocesses / a whole animation
def test_a_damaged_cache_entry_is_recompiled_with_one_warning(tmp_path):
    _cache_cases(tmp_path, [("nbi", "truncated"), ("nbc", "empty"), ("nbi", "garbage")])


@pytest.mark.slow
def test_every_kind_of_damage_to_either_cache_file_is_recompiled(tmp_path):
    _cache_cases(tmp_path, [(w, d) for w in ("nbi", "nbc") for d in ("truncated", "empty", "garbage")])


def test_no_writable_cache_folder_compiles_in_memory_with_one_line(monkeypatch, capsys):
    from uuvpid import _jit

    monkeypatch.setattr(_jit, "_usable", lambda folder, private=None: False)
    monkeypatch.setattr(_jit, "_WARNED", set())
    monkeypatch.setattr(_jit, "CACHE_DIR", _jit.CACHE_DIR)
    import numba

    monkeypatch.setattr(numba.config, "CACHE_DIR", numba.config.CACHE_DIR)
    _jit._configure()
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and "NUMBA_CACHE_DIR" in err[0] and "in memory" in err[0]
    assert _jit.CACHE_DIR is None

    @_jit.njit
    def g(x):
        return x * 2.0

    assert g(2.0) == 4.0


def _system_python() -> str | None:
    """An interpreter of this Python version that another user can run (as root, the tests run
    the read-only install as 'nobody', whom file modes stop)."""
    import shutil

    exe = shutil.which(f"python{sys.version_info.major}.{sys.version_info.minor}", path="/usr/bin:/bin")
    if exe and os.access(exe, os.X_OK) and "/root/" not in os.path.realpath(exe):
        return exe
    return None


@pytest.mark.slow
def test_a_read_only_install_and_a_read_only_cache_still_simulate():
    """A non-editable install into a folder made read-only, a read-only HOME and an unwritable
    NUMBA_CACHE_DIR: the kernels go to the next writable folder, with one line; then a damaged
    cache there is recompiled with one warning.

    As root (whom file modes do not stop), the commands run as 'nobody', in a folder of their own
    under the temporary folder (pytest's base folder is private to root)."""
    import shutil
    import tempfile

    base = Path(tempfile.mkdtemp(prefix="uuvpid-readonly-"))
    base.chmod(0o755)
    target, home, scratch = base / "site", base / "home", base / "tmp"
    try:
        r = subprocess.run(
            [sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--target", str(target), str(ROOT)],
            capture_output=True,
            text=True,
            timeout=900,
        )
        assert r.returncode == 0, r.stderr[-2000:]
        assert (target / "uuvpid" / "_jit.py").is_file()
        home.mkdir()
        scratch.mkdir()
        scratch.chmod(0o777)
        site = [p for p in sys.path if p.endswith("site-packages")]
        env = {
            "PATH": "/usr/bin:/bin",
            "PYTHONPATH": os.pathsep.join([str(target), *site]),
            "HOME": str(home),
            "NUMBA_CACHE_DIR": str(home / "numba"),
            "TMPDIR": str(scratch),
            "UUVPID_PARALLEL_COMPILE": "0",
            "NUMBA_NUM_THREADS": "1",
        }
        kw: dict = {}
        exe = sys.executable
        if IS_ROOT:
            exe = _system_python()
            if exe is None:
                pytest.skip("running as root without an interpreter another user can run")
            kw = {"user": 65534, "group": 65534}
            # 'nobody' must reach the test environment's packages, which a clone in a private
            # folder (mktemp -d makes it 0700) hides: that is the checkout's layout, not the tool's
            probe = subprocess.run(
                [exe, "-c", "import numpy, numba"], capture_output=True, text=True, env=env, cwd=scratch, **kw
            )
            if probe.returncode != 0:
                pytest.skip(
                    "running as root in a checkout 'nobody' cannot read (its site-packages: "
                    f"{probe.stderr.strip().splitlines()[-1] if probe.stderr.strip() else 'unreadable'})"
                )
        for p in (target, home):
            subprocess.run(["chmod", "-R", "a-w", str(p)], check=True)
        code = "from uuvpid.cli import main; import sys; sys.exit(main(sys.argv[1:]))"
        argv = [exe, "-c", code, "simulate", "--steps", "20", "--quiet", "--eta0", "1,0,0,0,0,0"]
        r = subprocess.run(argv, capture_output=True, text=True, env=env, timeout=1800, cwd=scratch, **kw)
        assert r.returncode == 0, r.stderr[-3000:]
        lines = r.stderr.splitlines()
        assert len(lines) == 1, "\n".join(lines)
        assert "NUMBA_CACHE_DIR" in lines[0] and "using the temporary folder" in lines[0], lines[0]
        caches = list(scratch.rglob("*.nbi"))
        assert caches, "the kernels were not cached in the writable fallback"
        for k, f in enumerate(caches):  # damage every entry: truncated, empty, garbage
            data = f.read_bytes()
            f.write_bytes([data[: len(data) // 2], b"", os.urandom(300)][k % 3])
        r = subprocess.run(argv, capture_output=True, text=True, env=env, timeout=1800, cwd=scratch, **kw)
        assert r.returncode == 0, r.stderr[-3000:]
        lines = r.stderr.splitlines()
        assert len(lines) == 2 and "damaged kernel cache entry" in lines[1], "\n".join(lines)
        assert "Traceback" not in r.stderr
    finally:
        subprocess.run(["chmod", "-R", "u+w", str(base)], check=False)
        shutil.rmtree(base, ignore_errors=True)


def test_a_second_lock_in_the_same_process_is_refused(work, capsys):
    run = work / "run"
    with RunLock(run, "uuvpid train"):
        with pytest.raises(LockedError, match=f"pid {os.getpid()}"):
            with RunLock(run):
                pass
        _bad(capsys, work, ["train", "--out", run, "--overwrite"], f"pid {os.getpid()}", "uuvpid train")
    assert not run.exists()


def test_a_bundle_that_overflows_at_rest_is_refused(controllers):
    from uuvpid.interop.runtime import Controller

    b = _tampered(
        controllers["policy"].bundle,
        lambda b: b["policy"].__setitem__("weights", [1e308] * len(b["policy"]["weights"])),
    )
    with pytest.raises(ValueError, match="at rest"):
        Controller(b)


def test_rotor_speeds_refuse_forces_beyond_the_limits(controllers):
    c = controllers["naive"]
    with pytest.raises(ValueError, match=r"forces\[1\]"):
        c.rotor_speeds([0.0, 1e9] + [0.0] * (c.n_thrusters - 2))
    with pytest.raises(ValueError, match=r"forces\[0\]"):
        c.rotor_speeds([math.nan] * c.n_thrusters)


def test_the_writer_never_replaces_a_device_or_a_pipe(tmp_path):
    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    with pytest.raises(PathError, match="regular file"):
        atomic_write_text(fifo, "x")
    assert stat.S_ISFIFO(fifo.stat().st_mode)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["pipe"]
