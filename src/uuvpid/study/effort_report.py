"""The report's section on control effort, disk margins and the robustness map (docs/effort_and_margins.md).

`effort_section` renders, from ``metrics.json`` (``effort`` and ``margins`` of every controller),
``robustness.json`` and the figures of a run directory, the Markdown lines that
`uuvpid.study.report` puts after the per-scenario results (and `uuvpid.study.html_report` shows
through it).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from .metrics import controllers_of
from .tables import fmt, markdown_table

__all__ = ["effort_section"]


def _num(x):
    return x if isinstance(x, (int, float)) and not isinstance(x, bool) else None


def _effort_rows(metrics: dict) -> list[list[str]]:
    from .plots import order_controllers

    rows = []
    for s, per in metrics.items():
        for c in order_controllers(controllers_of(per)):
            e = per[c].get("effort")
            if not isinstance(e, dict):
                continue
            steady = fmt(_num(e.get("steady_saturated_pct")), ".1f")
            worst = _num(e.get("steady_saturated_pct_max"))
            if worst is not None and steady != "n/a":
                steady += f" (worst {worst:.1f})"
            rows.append(
                [
                    f"`{s}`",
                    f"`{c}`",
                    fmt(_num(e.get("saturated_pct")), ".1f"),
                    steady,
                    fmt(_num(e.get("mean_abs_thrust_fraction")), ".3f"),
                    fmt(_num(e.get("thrust_rate_rms")), ".4g"),
                ]
            )
    return rows


def _margin_rows(metrics: dict) -> tuple[list[list[str]], list[str]]:
    from .plots import order_controllers

    seen: dict = {}
    for per in metrics.values():
        for c in controllers_of(per):
            if c not in seen and isinstance(per[c].get("margins"), dict):
                seen[c] = per[c]["margins"]
    rows, notes = [], []
    for c in order_controllers(list(seen)):
        m = seen[c]
        if "unavailable" in m:
            notes.append(f"`{c}`: {m['unavailable']}")
            continue
        gain = "inf" if m.get("gain_infinite") else fmt(_num(m.get("gain_db")), ".2f")
        stable = "stable" if m.get("closed_loop_stable") else "**unstable**"
        rows.append(
            [
                f"`{c}`",
                gain,
                fmt(_num(m.get("phase_deg")), ".1f"),
                fmt(_num(m.get("disk_margin")), ".3f"),
                fmt(_num(m.get("frequency_rad_s")), ".3g"),
                f"{stable} (max abs z {fmt(_num(m.get('spectral_radius')), '.6f')})",
            ]
        )
    return rows, notes


def _robustness_lines(rob: dict) -> list[str]:
    L: list[str] = []
    for f, d in rob.get("factors", {}).items():
        scales = d.get("scales", [])
        rows = []
        for c, e in d.get("controllers", {}).items():
            cells = []
            for m, dv in zip(e.get("mse", []), e.get("diverged_pct", [])):
                cell = "all diverged" if m is None else fmt(m, ".3g")
                if m is not None and dv:
                    cell += f" ({dv:.0f} % div.)"
                cells.append(cell)
            rows.append([f"`{c}`", *cells])
        if rows:
            L += [f"MSE, plant {f.replace('_', ' ')} x scale:", ""]
            L += [markdown_table(["controller", *[f"x{x:g}" for x in scales]], rows), ""]
    return L


def effort_section(run: Path, metrics: dict, fig: Callable[[str, str], list[str]]) -> list[str]:
    """Markdown lines of the section; ``fig(name, caption)`` places a figure of ``figures/`` (it
    returns no line when the figure is not there). Empty when the run has none of the three."""
    from ..rundir import RunDir

    L: list[str] = []
    rows = _effort_rows(metrics)
    if rows:
        L += ["### Control effort", ""]
        L += [
            "From the force command each thruster applied at each step (after allocation, actuator "
            "noise and the clip; docs/effort_and_margins.md §1): the % of steps with a thruster at "
            "its forward or reverse limit, the same after 20 s (the worst episode in brackets), the "
            "mean |f| / f_max and the RMS rate of change of the commands. Means over the "
            "non-diverged episodes.",
            "",
        ]
        L += [
            markdown_table(
                [
                    "scenario",
                    "controller",
                    "saturated %",
                    "steady saturated % (after 20 s)",
                    "mean abs f / f_max",
                    "thrust rate RMS [N/s]",
                ],
                rows,
            ),
            "",
        ]
        for s in metrics:
            L += fig(f"thrust_{s}.png", f"Thruster force commands of one episode, {s}")
    mrows, notes = _margin_rows(metrics)
    if mrows or notes:
        L += ["### Stability margins at rest", ""]
        L += [
            "Multiloop disk margins (python-control `disk_margins`, balanced) of each controller's loop "
            "linearised at the set-point, sampled at the control period, broken at the plant input "
            "(the thruster force commands, all perturbed at once and independently): every thruster's "
            "gain may be multiplied by a factor within +-gain dB, or its phase shifted by +-phase, "
            "without losing stability (docs/effort_and_margins.md §2). A guarantee for the linear "
            "loop near rest, not for the saturated or state-dependent one.",
            "",
        ]
        if mrows:
            L += [
                markdown_table(
                    [
                        "controller",
                        "gain margin [dB]",
                        "phase margin [deg]",
                        "disk margin alpha",
                        "at [rad/s]",
                        "closed loop at rest",
                    ],
                    mrows,
                ),
                "",
            ]
        L += [f"- {n}" for n in notes] + ([""] if notes else [])
    rob = RunDir(run).read_robustness()
    if rob is not None:
        L += ["### Robustness map", ""]
        what = ", ".join(k.replace("_", " ") for k in rob.get("factors", {}))
        L += [
            f"Each controller on plants whose {what} "
            f"is scaled one at a time, its model nominal; {rob.get('episodes')} episodes of "
            f"{rob.get('steps')} steps per plant from the `{rob.get('scenario')}` initial states, no "
            "disturbance (docs/effort_and_margins.md §3).",
            "",
        ]
        L += _robustness_lines(rob)
        if rob.get("skipped"):
            L += [f"Not mapped (not rebuilt from train/): {', '.join(rob['skipped'])}.", ""]
        L += fig("robustness.png", "Robustness map: MSE against the plant's scale factors")
    return L
