"""Results of a sweep: one table of every cell, and statistics across training seeds.

Files (docs/sweeps.md §5): ``results.csv`` has one row per cell x scenario x controller, with the
grid's columns and every metric of the cell's ``metrics.json`` (`uuvpid.study.evaluate`), and
``results.parquet`` the same when pyarrow is installed. ``summary.json`` and ``summary.md`` give,
for each group (the cells that differ only by their training seed) and scenario, the mean, the
standard deviation and a 95 % bootstrap confidence interval across seeds, and the comparison
with the naive PID paired on the common episodes; ``figures/sweep_<scenario>.png`` compares the
groups.

Statistics (docs/sweeps.md §6). The unit of replication is the training seed: every cell of a
group is evaluated on the same episodes, so the spread across its cells is the spread of training
alone. For a metric with values x_1..x_n over the n seeds of a group: the mean, the standard
deviation (ddof 1) and a percentile bootstrap interval of the mean (`bootstrap_ci`: 10 000
resamples of the seeds with replacement). The paired comparison starts from each cell's own
comparison on the common episodes (`uuvpid.study.metrics.add_paired_statistics`: r_s, the
geometric mean over episodes of MSE / MSE of the naive PID); across seeds it reports the geometric
mean of r_s, the bootstrap interval of that geometric mean (resampling log r_s), and in how many
seeds and episodes the controller is better. The generators are derived from one seed and the
labels of the statistic, so an interval does not change when other groups join the grid.
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import math
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

import numpy as np

from ..fileio import atomic_write_bytes
from .metrics import METRIC_KEYS, NON_CONTROLLER_KEYS
from .tables import fmt, markdown_table

__all__ = [
    "BOOTSTRAP_RESAMPLES",
    "DOF_NAMES",
    "bootstrap_ci",
    "describe",
    "group_cells",
    "metrics_by_seed",
    "paired_across_seeds",
    "result_rows",
    "summarize_sweep",
    "write_results",
]

BOOTSTRAP_RESAMPLES = 10_000
LEVEL = 0.95
DOF_NAMES = ("x", "y", "z", "phi", "theta", "psi")
STATS_SEED = 0  # the bootstrap's generators derive from it (docs/sweeps.md §6)
_CELL_COLUMNS = ("validation_cost", "attempts", "host", "node_id", "wall_s", "train_wall_s", "eval_wall_s")


def bootstrap_ci(
    x,
    rng: np.random.Generator,
    *,
    n_boot: int = BOOTSTRAP_RESAMPLES,
    level: float = LEVEL,
    statistic: Callable = np.mean,
) -> tuple[float, float]:
    """Percentile bootstrap interval of ``statistic`` of the sample ``x`` (n,).

    ``n_boot`` resamples of n values drawn with replacement by ``rng``; the interval is the
    (1 - level) / 2 and (1 + level) / 2 quantiles of the resampled statistic
    (``statistic(a, axis=1)`` on the (n_boot, n) array). NaN for n < 2 (no spread to resample).
    """
    a = np.asarray(x, dtype=float).ravel()
    if a.size < 2:
        return (math.nan, math.nan)
    if not 0 < level < 1:
        raise ValueError(f"level: expected a number in (0, 1), got {level!r}")
    s = statistic(a[rng.integers(0, a.size, size=(int(n_boot), a.size))], axis=1)
    lo, hi = np.quantile(s, [(1 - level) / 2, (1 + level) / 2])
    return (float(lo), float(hi))


def _rng(*labels) -> np.random.Generator:
    """A generator keyed on the labels of a statistic (stable when the grid grows)."""
    h = hashlib.sha256(json.dumps([str(x) for x in labels]).encode()).digest()
    return np.random.default_rng(np.random.SeedSequence([STATS_SEED, int.from_bytes(h[:16], "little")]))


def _finite(values) -> np.ndarray:
    a = np.array([np.nan if v is None else v for v in values], dtype=float)
    return a[np.isfinite(a)]


def describe(values: Sequence, rng: np.random.Generator) -> dict:
    """Across-seed statistics of one metric: {n, missing, mean, std (ddof 1), ci_lo, ci_hi, min,
    max}; None (null) where undefined (no finite value; std and CI need two)."""
    a = _finite(values)
    n = int(a.size)
    lo, hi = bootstrap_ci(a, rng)

    def num(x):
        return float(x) if x is not None and math.isfinite(x) else None

    return {
        "n": n,
        "missing": len(values) - n,
        "mean": num(a.mean()) if n else None,
        "std": num(a.std(ddof=1)) if n > 1 else None,
        "ci_lo": num(lo),
        "ci_hi": num(hi),
        "min": num(a.min()) if n else None,
        "max": num(a.max()) if n else None,
    }


def paired_across_seeds(per_seed: Sequence[Mapping | None], rng: np.random.Generator) -> dict:
    """The paired comparison with the naive PID across seeds.

    ``per_seed``: each seed's ``paired_vs_naive`` entry of metrics.json (``gmean_ratio``,
    ``better_episodes``, ``episodes``; None when missing). Returns the geometric mean over seeds
    of the per-seed ratios r_s, its 95 % bootstrap interval (on log r_s), the seeds with r_s < 1,
    and the episodes better over all seeds.
    """
    ok = [p for p in per_seed if isinstance(p, Mapping)]
    r = _finite([p.get("gmean_ratio") for p in ok])
    r = r[r > 0]
    logs = np.log(r)
    lo, hi = bootstrap_ci(logs, rng)
    ex = lambda x: float(math.exp(x)) if math.isfinite(x) else None  # noqa: E731
    return {
        "gmean_ratio": ex(float(logs.mean())) if logs.size else None,
        "ci_lo": ex(lo),
        "ci_hi": ex(hi),
        "seeds": int(logs.size),
        "seeds_better": int(np.sum(r < 1)),
        "episodes_better": int(sum(int(p.get("better_episodes") or 0) for p in ok)),
        "episodes": int(sum(int(p.get("episodes") or 0) for p in ok)),
        "missing": len(per_seed) - int(logs.size),
    }


# ---------------------------------------------------------------------------------------------
# results.csv


def _scalar_metrics(m: Mapping) -> dict:
    """The metrics of one controller as flat columns (lists and tables spread out)."""
    out: dict = {}
    for k, v in m.items():
        if k == "final_abs_error_per_dof" and isinstance(v, list):
            out.update({f"final_abs_error_{d}": x for d, x in zip(DOF_NAMES, v)})
        elif isinstance(v, Mapping):
            out.update({f"{k}_{kk}": vv for kk, vv in v.items() if not isinstance(vv, (Mapping, list))})
        elif k == "mse_per_episode":
            continue  # per episode, not a metric: written last, as JSON
        elif v is None or isinstance(v, (bool, int, float, str)):
            out[k] = v
    if "mse_per_episode" in m:
        out["mse_per_episode"] = json.dumps(m["mse_per_episode"])
    return out


def result_rows(sweep, store) -> tuple[list[dict], list[str]]:
    """Rows (one per done cell x scenario x controller) and their columns, in a stable order."""
    rows, metric_cols = [], {}
    for c in sweep.cells:
        rec = store.read(c.id)
        if rec is None or rec["status"] != "ok":
            continue
        m = store.metrics(c.id)
        info = rec.get("info") or {}
        cell = {
            "validation_cost": (info.get("validation_cost") or {}).get(c.variant),
            "attempts": rec.get("attempts"),
            "host": info.get("host"),
            "node_id": info.get("node_id"),
            "wall_s": info.get("wall_s"),
            "train_wall_s": info.get("train_wall_s"),
            "eval_wall_s": info.get("eval_wall_s"),
        }
        for sc in sweep.scenarios:
            for ctrl, cm in (m.get(sc) or {}).items():
                if ctrl in NON_CONTROLLER_KEYS:
                    continue
                flat = _scalar_metrics(cm)
                metric_cols.update(dict.fromkeys(flat))
                rows.append(
                    {
                        "cell_id": c.id,
                        **c.values,
                        "evaluation_seed": c.evaluation_seed,
                        "scenario": sc,
                        "controller": ctrl,
                        **flat,
                        **cell,
                    }
                )
    cols = ["cell_id", *sweep.columns, "evaluation_seed", "scenario", "controller"]
    per_ep = ["mse_per_episode"] if "mse_per_episode" in metric_cols else []
    cols += [k for k in metric_cols if k not in per_ep] + per_ep + list(_CELL_COLUMNS)
    return rows, cols


def _csv_text(rows: list[dict], cols: list[str]) -> str:
    buf = io.StringIO(newline="")
    w = csv.DictWriter(buf, fieldnames=cols, extrasaction="ignore")
    w.writeheader()
    for r in rows:
        w.writerow({k: (json.dumps(v) if isinstance(v, (list, dict)) else v) for k, v in r.items()})
    return buf.getvalue()


def _write_parquet(path: Path, rows: list[dict], cols: list[str]) -> bool:
    """``results.parquet`` when pyarrow is installed (typed columns; lists as JSON text)."""
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        return False
    data = {}
    for k in cols:
        vals = [r.get(k) for r in rows]
        present = [v for v in vals if v is not None]
        if present and all(isinstance(v, bool) for v in present):
            data[k] = pa.array(vals, type=pa.bool_())
        elif present and all(isinstance(v, int) and not isinstance(v, bool) for v in present):
            data[k] = pa.array(vals, type=pa.int64())
        elif present and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in present):
            data[k] = pa.array([None if v is None else float(v) for v in vals], type=pa.float64())
        else:
            data[k] = pa.array(
                [None if v is None else (v if isinstance(v, str) else json.dumps(v)) for v in vals],
                type=pa.string(),
            )
    buf = pa.BufferOutputStream()
    pq.write_table(pa.table(data), buf)
    _put(path, buf.getvalue().to_pybytes())
    return True


# ---------------------------------------------------------------------------------------------
# groups and their statistics


def _label(values: Mapping) -> str:
    if list(values) == ["variant"]:
        return str(values["variant"])
    return ", ".join(f"{k}={v if isinstance(v, str) else json.dumps(v)}" for k, v in values.items()) or "all"


def group_cells(sweep) -> list[tuple[dict, list]]:
    """[(group values, cells)]: the cells that differ only by training seed, in grid order."""
    cols = sweep.group_columns()
    groups: dict = {}
    for c in sweep.cells:
        key = json.dumps([c.values[k] for k in cols])
        groups.setdefault(key, ({k: c.values[k] for k in cols}, []))[1].append(c)
    return list(groups.values())


def summarize_sweep(sweep, store) -> dict:
    """Statistics across seeds of every group x scenario x controller (docs/sweeps.md §6)."""
    groups = []
    for values, cells in group_cells(sweep):
        label = _label(values)
        metrics = {}
        done = []
        for c in cells:
            rec = store.read(c.id)
            if rec is not None and rec["status"] == "ok":
                metrics[c.id] = store.metrics(c.id)
                done.append(c)
        g = {
            "label": label,
            "values": values,
            "cells": [c.id for c in cells],
            "done": [c.id for c in done],
            "seeds": [c.seed for c in done],
            "variant": cells[0].variant,
            "scenarios": {},
        }
        for sc in sweep.scenarios:
            per_ctrl = {}
            one = (metrics[done[0].id].get(sc) or {}) if done else {}
            names = [n for n in one if n not in NON_CONTROLLER_KEYS]
            for ctrl in names:
                ms = [(metrics[c.id].get(sc) or {}).get(ctrl) or {} for c in done]
                st: dict = {
                    k: describe([m.get(k) for m in ms], _rng(label, sc, ctrl, k)) for k in METRIC_KEYS
                }
                st["per_seed_mse"] = [m.get("mse") for m in ms]
                if ctrl != "naive":
                    st["paired_vs_naive"] = paired_across_seeds(
                        [m.get("paired_vs_naive") for m in ms], _rng(label, sc, ctrl, "paired")
                    )
                    st["per_seed_ratio"] = [(m.get("paired_vs_naive") or {}).get("gmean_ratio") for m in ms]
                per_ctrl[ctrl] = st
            g["scenarios"][sc] = per_ctrl
        groups.append(g)
    status = {c.id: store.status(c.id) for c in sweep.cells}
    failed = []
    for c in sweep.cells:
        if status[c.id] == "failed":
            rec = store.read(c.id) or {}
            failed.append(
                {
                    "id": c.id,
                    "values": c.values,
                    "attempts": rec.get("attempts"),
                    "error": rec.get("error", ""),
                }
            )
    first = next((store.metrics(c.id) for c in sweep.cells if status[c.id] == "done"), None)
    ep: dict = {}
    if first:
        sc0: dict = next(iter(first.values()), {})
        naive = sc0.get("naive", {})
        ep = {"episodes": naive.get("episodes"), "steps": naive.get("steps")}
    return {
        "name": sweep.name,
        "base": sweep.base.name,
        "base_config_hash": sweep.base.hash(),
        "columns": list(sweep.columns),
        "group_columns": list(sweep.group_columns()),
        "scenarios": list(sweep.scenarios),
        "evaluation_seed": sweep.evaluation_seed,
        **ep,
        "cells": len(sweep.cells),
        "done": sum(s == "done" for s in status.values()),
        "failed": failed,
        "missing": [c.id for c in sweep.cells if status[c.id] == "missing"],
        "bootstrap": {"resamples": BOOTSTRAP_RESAMPLES, "level": LEVEL, "seed": STATS_SEED},
        "groups": groups,
    }


def metrics_by_seed(sweep, store) -> dict:
    """``{seed: {scenario: {controller: metrics}}}`` of the finished cells, the cells of one seed
    merged (the layout of `uuvpid.study.seeds.summarize_seeds`). A controller evaluated in
    several cells of a seed (the naive PID: the same episodes, the same numbers) is kept once.
    When the grid has columns besides seed and variant, the key is ``"SEED (col=value, ...)"``."""
    out: dict = {}
    by_variant_only = set(sweep.group_columns()) <= {"variant"}
    for values, cells in group_cells(sweep):
        label = "" if by_variant_only else _label({k: v for k, v in values.items() if k != "variant"})
        for c in cells:
            rec = store.read(c.id)
            if rec is None or rec["status"] != "ok":
                continue
            key = f"{c.seed} ({label})" if label else str(c.seed)
            for sc, per in store.metrics(c.id).items():
                dest = out.setdefault(key, {}).setdefault(sc, {})
                for ctrl, m in per.items():
                    if ctrl not in NON_CONTROLLER_KEYS:
                        dest.setdefault(ctrl, m)
    return out


# ---------------------------------------------------------------------------------------------
# summary.md and the figures


def _ci(st: Mapping, spec: str) -> str:
    if st.get("mean") is None:
        return "n/a"
    s = f"{fmt(st['mean'], spec)} ± {fmt(st.get('std'), spec)}"
    if st.get("ci_lo") is not None:
        s += f" [{fmt(st['ci_lo'], spec)}, {fmt(st['ci_hi'], spec)}]"
    return s


def _paired_text(p: Mapping | None) -> tuple[str, str, str]:
    if not p or p.get("gmean_ratio") is None:
        return "n/a", "n/a", "n/a"
    r = fmt(p["gmean_ratio"], ".3f")
    if p.get("ci_lo") is not None:
        r += f" [{fmt(p['ci_lo'], '.3f')}, {fmt(p['ci_hi'], '.3f')}]"
    return r, f"{p['seeds_better']}/{p['seeds']}", f"{p['episodes_better']}/{p['episodes']}"


def _md(summary: dict, figures: Mapping[str, str]) -> str:
    s = summary
    L = [
        f"# Sweep `{s['name']}`: {s['cells']} cells ({s['done']} done, {len(s['failed'])} failed, "
        f"{len(s['missing'])} not run)",
        "",
        f"Base config `{s['base']}` (hash `{s['base_config_hash']}`). Every cell trains one variant "
        "with one training seed and is evaluated beside the naive PID on the same episodes: evaluation seed "
        f"{s['evaluation_seed']}, {s.get('episodes', '?')} episodes x {s.get('steps', '?')} steps per "
        "scenario. A group is the cells that differ only by their training seed "
        f"(grid columns: {', '.join(f'`{c}`' for c in s['columns'])}).",
        "",
        f"Cells: mean ± std across seeds [95 % bootstrap CI of the mean, {s['bootstrap']['resamples']} "
        "resamples of the seeds]. Paired: geometric mean across seeds of each seed's geometric-mean MSE "
        "ratio to the naive PID on the same episodes [95 % bootstrap CI]; below 1 is better "
        "(docs/sweeps.md §6).",
        "",
    ]
    for sc in s["scenarios"]:
        L += [f"## `{sc}`", ""]
        rows = []
        naive = [(g["label"], g["scenarios"].get(sc, {}).get("naive")) for g in s["groups"]]
        naive = [(lab, st) for lab, st in naive if st]
        same = len({json.dumps({k: st[k] for k in METRIC_KEYS}, sort_keys=True) for _, st in naive}) == 1
        for lab, st in naive[:1] if same else naive:
            rows.append(
                [
                    f"naive PID{'' if same else f' ({lab})'}",
                    st["mse"]["n"],
                    _ci(st["mse"], ".3g"),
                    "1",
                    "",
                    "",
                    _ci(st["state_stability_pct"], ".1f"),
                    _ci(st["param_stability_rigorous_pct"], ".1f"),
                ]
            )
        for g in s["groups"]:
            per = g["scenarios"].get(sc, {})
            if not per.get(g["variant"]):
                rows.append([f"`{g['label']}`", 0, "n/a (no finished cell)", "n/a", "", "", "n/a", "n/a"])
                continue
            # the cell's variant, then what the cells evaluated beside it ([evaluate] controllers)
            for ctrl in [g["variant"], *(c for c in per if c not in ("naive", g["variant"]))]:
                st = per[ctrl]
                r, sb, eb = _paired_text(st.get("paired_vs_naive"))
                name = f"`{g['label']}`" + ("" if ctrl == g["variant"] else f": `{ctrl}`")
                rows.append(
                    [
                        name,
                        st["mse"]["n"],
                        _ci(st["mse"], ".3g"),
                        r,
                        sb,
                        eb,
                        _ci(st["state_stability_pct"], ".1f"),
                        _ci(st["param_stability_rigorous_pct"], ".1f"),
                    ]
                )
        L += [
            markdown_table(
                [
                    "group",
                    "seeds",
                    "MSE",
                    "MSE / naive, paired",
                    "seeds better",
                    "episodes better",
                    "state stability [%]",
                    "rigorous parameter stability [%]",
                ],
                rows,
            ),
            "",
        ]
        if sc in figures:
            L += [f"![{sc}]({figures[sc]})", ""]
    if s["failed"]:
        L += [
            "## Failed cells",
            "",
            "Re-run the same command to retry them.",
            "",
            markdown_table(
                ["cell", "values", "attempts", "error"],
                [
                    [
                        f"`{f['id']}`",
                        _label(f["values"]),
                        f["attempts"],
                        str(f["error"]).replace("|", "\\|")[:200],
                    ]
                    for f in s["failed"]
                ],
            ),
            "",
        ]
    if s["missing"]:
        L += [f"{len(s['missing'])} cell(s) not run yet (interrupted): re-run the same command.", ""]
    return "\n".join(L)


def _plot(summary: dict, sc: str, path: Path) -> None:
    """Per group: MSE of every seed (dots, log scale) with the mean and its CI, and the paired
    ratio to the naive PID of every seed with the geometric mean and its CI."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.ticker import FuncFormatter

    from .plots import controller_color, scenario_title

    groups = [g for g in summary["groups"] if g["scenarios"].get(sc, {}).get(g["variant"])]
    n = len(groups)
    fig = Figure(figsize=(max(6.0, 2.0 + 1.1 * n) * 1.6, 4.4), layout="constrained")
    FigureCanvasAgg(fig)
    ax_m, ax_r = fig.subplots(1, 2)
    x = np.arange(n)
    for i, g in enumerate(groups):
        st = g["scenarios"][sc][g["variant"]]
        col = controller_color(g["variant"])
        pv = st.get("paired_vs_naive") or {}
        for ax, vals, mean, lo, hi in (
            (ax_m, st["per_seed_mse"], st["mse"]["mean"], st["mse"]["ci_lo"], st["mse"]["ci_hi"]),
            (ax_r, st.get("per_seed_ratio", []), pv.get("gmean_ratio"), pv.get("ci_lo"), pv.get("ci_hi")),
        ):
            v = _finite(vals)
            v = v[v > 0]
            if v.size:
                ax.scatter(i + np.linspace(-0.15, 0.15, v.size), v, s=16, color=col, alpha=0.75, zorder=3)
            if mean is not None and mean > 0:
                err = None
                if lo is not None and hi is not None:
                    err = [[max(mean - lo, 0.0)], [max(hi - mean, 0.0)]]
                ax.errorbar([i + 0.3], [mean], yerr=err, fmt="D", color="k", ms=5, capsize=4, zorder=4)
    naive = {
        g["scenarios"][sc]["naive"]["mse"]["mean"]
        for g in groups
        if g["scenarios"][sc].get("naive") and g["scenarios"][sc]["naive"]["mse"]["mean"]
    }
    for j, m in enumerate(sorted(naive)):
        ax_m.axhline(
            m, color=controller_color("naive"), ls="--", lw=1.2, label="naive PID" if j == 0 else None
        )
    ax_r.axhline(1.0, color=controller_color("naive"), ls="--", lw=1.2, label="naive PID (ratio 1)")
    labels = [g["label"].replace(", ", "\n") for g in groups]
    for ax, ylab in (
        (ax_m, "MSE [m², rad²]  (dots: seeds; ◆: mean, 95 % CI)"),
        (ax_r, "MSE / naive PID, paired  (◆: geometric mean, 95 % CI)"),
    ):
        ax.set_yscale("log")
        ax.set_ylabel(ylab, fontsize=8)
        ax.set_xticks(x, labels, rotation=30, ha="right", fontsize=8)
        ax.set_xlim(-0.6, n - 0.4)
        ax.grid(axis="y", alpha=0.3, which="both")
        ax.legend(fontsize=8, loc="best")
    plain = FuncFormatter(lambda v, _: f"{v:g}")  # ratios near 1: 1.05, not 1.05 x 10^0
    ax_r.yaxis.set_major_formatter(plain)
    ax_r.yaxis.set_minor_formatter(plain)
    fig.suptitle(
        f"{scenario_title(sc)}: {n} group(s) across training seeds, common evaluation episodes", fontsize=10
    )
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    _put(path, buf.getvalue())


def write_results(out: str | Path, sweep, store) -> list[Path]:
    """Write results.csv (and .parquet), summary.json, summary.md and the figures; their paths."""
    out = Path(out)
    rows, cols = result_rows(sweep, store)
    written = [_put(out / "results.csv", _csv_text(rows, cols).encode())]
    if _write_parquet(out / "results.parquet", rows, cols):
        written.append(out / "results.parquet")
    summary = summarize_sweep(sweep, store)
    figures = {}
    if summary["done"]:
        (out / "figures").mkdir(exist_ok=True)
        for sc in summary["scenarios"]:
            if any(g["scenarios"].get(sc, {}).get(g["variant"]) for g in summary["groups"]):
                name = f"figures/sweep_{_safe(sc)}.png"
                _plot(summary, sc, out / name)
                figures[sc] = name
                written.append(out / name)
    written.append(_put(out / "summary.json", (json.dumps(summary, indent=1) + "\n").encode()))
    written.append(_put(out / "summary.md", (_md(summary, figures) + "\n").encode()))
    return written


def _put(path: Path, data: bytes) -> Path:
    """Write atomically unless unchanged (a re-run with nothing to do changes no file)."""
    if not (path.is_file() and path.read_bytes() == data):
        atomic_write_bytes(path, data)
    return path


def _safe(name: str) -> str:
    return "".join(ch if ch.isalnum() or ch in "-_." else "_" for ch in name)
