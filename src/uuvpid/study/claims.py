"""The paper's claims (a)-(f), judged from the numbers of one run, as data.

`evaluate_claims` reads the metrics of a run (``metrics.json``, and optionally its time series)
and returns one `Claim` per claim of the paper: a verdict and the numbers behind it. Nothing here
writes text for the report beyond the claim's statement and, for a claim that could not be
tested, the reason; `uuvpid.study.report` renders the evidence.

Verdicts: *reproduced*, *not reproduced*, or *not testable here* (a needed controller, scenario
or metric was not evaluated). The criteria, with the thresholds below:

- (a) the naive PID has the lower MSE in a majority of the scenarios;
- (b) the ratio MSE(LB) / MSE(naive) is lower in every disturbed scenario than in the undisturbed one;
- (c) the state stabilities of both controllers are within ``SIMILAR_PP`` in every scenario;
- (d) the naive PID is at 100 % on both parameter checks and the LB PID below 100 % on one of them;
- (e) the LB PID's state stability exceeds its parameter stability (paper's check) by more than
  ``GAP_PP`` in every scenario;
- (f) neither controller regulates z and psi (``REGULATED_TOL``) and the LB PID regulates more DOFs.

The metric keys are those of docs/training_and_evaluation.md §7.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = [
    "Claim",
    "DOFS",
    "FULL_PCT",
    "GAP_PP",
    "MATCH_FACTOR",
    "NOT_REPRODUCED",
    "NOT_TESTABLE",
    "REGULATED_TOL",
    "REPRODUCED",
    "SIMILAR_PP",
    "evaluate_claims",
    "is_disturbed",
    "match_horizon",
]

REPRODUCED = "reproduced"
NOT_REPRODUCED = "not reproduced"
NOT_TESTABLE = "not testable here"

# The paper gives no number for any of its qualitative words; each threshold below is our reading,
# stated in the report beside the verdict so that a reader can re-judge with another value.
#
# "Similar" state stability (claim (c)): one tenth of the 0-100 % scale. Much smaller and the
# spread of a percentage over the evaluation episodes would decide; much larger and a gap the
# paper's figures would show as a difference would still count as similar.
SIMILAR_PP = 10.0
# "Well above" (claim (e)): the same scale as "similar", so that a gap is "well above" exactly when
# the two numbers would not be "similar".
GAP_PP = 10.0
# "The LB PID matches the naive PID" (supporting detail of (b), never a verdict) while its mean
# squared error is within this factor of the naive PID's: a factor, because the squared errors
# fall by orders of magnitude over an episode; 2, so that noise around equality does not end it.
MATCH_FACTOR = 2.0
# m or rad, claim (f): a DOF whose final mean |error| is below this is "regulated". 2 cm and
# 0.02 rad (about 1.1 degrees) are a few per cent of the initial errors, up to 1 m and 0.1 to
# 0.5 rad (docs/training_and_evaluation.md §5): the DOF has come to its setpoint, not only closer.
REGULATED_TOL = 0.02
# A percentage that is the mean of all-true flags may come out a rounding below 100; it counts as
# 100 % (claim (d)). 1e-9 is far below one step in 100 % (1 / (episodes x steps)).
FULL_PCT = 100.0 - 1e-9
# The order of the per-DOF arrays (final_abs_error_per_dof), docs/conventions.md §2.
DOFS = ("x", "y", "z", "phi", "theta", "psi")


@dataclass(frozen=True)
class Claim:
    """One claim of the paper and its verdict on this run.

    Attributes
    ----------
    key : str
        ``"a"`` .. ``"f"``.
    statement : str
        The claim as tested here (with the threshold that makes it testable).
    verdict : str
        `REPRODUCED`, `NOT_REPRODUCED` or `NOT_TESTABLE`.
    evidence : dict
        The numbers behind the verdict (plain str, float, int, bool, list and dict: JSON-ready up
        to NaN); empty when the claim is not testable. The keys of each claim are listed in
        `evaluate_claims`.
    note : str
        Why the claim is not testable; empty otherwise.
    """

    key: str
    statement: str
    verdict: str
    evidence: dict = field(default_factory=dict, hash=False)
    note: str = ""


def is_disturbed(scenario: str, config=None) -> bool:
    """Whether a scenario has any disturbance (from the config when known, else by name)."""
    if config is not None and scenario in config.scenarios:
        sc = config.scenarios[scenario]
        return bool(
            sc.sensor_sigma_position
            or sc.sensor_sigma_orientation
            or sc.sensor_sigma_velocity
            or sc.has_actuator_noise
            or sc.has_current
        )
    return scenario != "nominal"


def _e2_mean(ts: dict | None, scenario: str, controller: str) -> np.ndarray | None:
    """Mean over episodes of the per-step squared error, shape (T + 1,) [m², rad² mixed], or None
    without time series."""
    if ts is None or f"{scenario}__{controller}" not in ts:
        return None
    from .metrics import squared_error

    return squared_error(ts[f"{scenario}__{controller}"]["eta"]).mean(axis=0)


def match_horizon(ts: dict | None, scenario: str) -> int | None:
    """First step >= 1 at which the LB PID's mean squared error exceeds MATCH_FACTOR x the naive's.

    Returns T + 1 if it never does (T steps), None without the time series of both controllers.
    """
    lb, nv = _e2_mean(ts, scenario, "lb"), _e2_mean(ts, scenario, "naive")
    if lb is None or nv is None:
        return None
    bad = np.nonzero(lb[1:] > MATCH_FACTOR * nv[1:])[0]
    return int(bad[0]) + 1 if bad.size else len(lb)


def _verdict(ok: bool) -> str:
    return REPRODUCED if ok else NOT_REPRODUCED


def evaluate_claims(metrics: dict, timeseries: dict | None = None, config=None) -> list[Claim]:
    """Judge the paper's claims (a)-(f) from a run's numbers.

    Parameters
    ----------
    metrics : dict
        ``{scenario: {controller: {mse, state_stability_pct, ...}}}`` (``metrics.json``, NaN for
        null).
    timeseries : dict, optional
        `uuvpid.study.evaluate.load_timeseries` output; adds supporting evidence to (b) (when the
        LB PID stops matching the naive PID), never changes a verdict.
    config : Config, optional
        Tells which scenarios are disturbed (otherwise every scenario but ``nominal`` is).

    Returns
    -------
    list of Claim
        In the order (a) .. (f). Evidence keys; ``scenarios`` are those where both ``naive`` and
        ``lb`` were evaluated, ``{s: {"naive": x, "lb": y}}`` is written *pair*:

        - (a) ``scenarios``, ``mse`` and ``final_mse`` (pairs), ``ratio`` ``{s: lb/naive}``,
          ``naive_wins`` (scenarios where the naive MSE is lower);
        - (b) ``reference`` (the undisturbed scenario), ``disturbed``, ``ratio`` ``{s: lb/naive}``,
          ``better`` (disturbed scenarios with a lower ratio than the reference), ``match_horizon``
          ``{s: step}`` (see `match_horizon`; None without time series) and ``steps`` (T);
        - (c) ``scenarios``, ``state_stability_pct`` (pairs), ``difference`` ``{s: lb - naive}``,
          ``close`` (scenarios within ``SIMILAR_PP``);
        - (d) ``scenarios``, ``paper_pct`` and ``rigorous_pct`` (pairs), ``naive_below_full``,
          ``lb_full`` (scenarios);
        - (e) ``scenarios``, ``state_pct``, ``paper_pct``, ``rigorous_pct`` (LB only, ``{s: x}``),
          ``gap`` ``{s: state - paper}``, ``wide`` (scenarios with a gap above ``GAP_PP``);
        - (f) ``scenarios`` (those with per-DOF errors), ``final_abs_error`` ``{s: {c: [6 floats]}}``
          [m, rad], ``regulated`` ``{s: {c: [DOF names]}}``, ``z_psi_unregulated``,
          ``lb_regulates_more`` (bools).
    """
    both = [s for s, per in metrics.items() if "naive" in per and "lb" in per]
    why_missing = ""
    if not both:
        have = sorted({c for per in metrics.values() for c in per})
        why_missing = (
            f"needs both the naive PID (`naive`) and the LB PID (`lb`) in the same "
            f"scenario; this run evaluated {', '.join(f'`{c}`' for c in have) or 'nothing'}."
        )

    def m(s: str, c: str, k: str) -> float:
        return float(metrics[s][c].get(k, float("nan")))

    def pair(k: str, scen: list[str]) -> dict:
        return {s: {"naive": m(s, "naive", k), "lb": m(s, "lb", k)} for s in scen}

    return [
        _claim_a(both, m, pair, why_missing),
        _claim_b(both, m, timeseries, config, why_missing),
        _claim_c(both, m, pair, why_missing),
        _claim_d(both, pair, why_missing),
        _claim_e(both, m, why_missing),
        _claim_f(metrics, both, why_missing),
    ]


def _claim_a(both, m, pair, why_missing) -> Claim:
    st = "The naive PID tracks the setpoint better than the LB PID overall (lower MSE)."
    if why_missing:
        return Claim("a", st, NOT_TESTABLE, note=why_missing)
    wins = [s for s in both if m(s, "naive", "mse") < m(s, "lb", "mse")]
    ev = {
        "scenarios": both,
        "mse": pair("mse", both),
        "final_mse": pair("final_mse", both),
        "ratio": {s: m(s, "lb", "mse") / m(s, "naive", "mse") for s in both},
        "naive_wins": wins,
    }
    return Claim("a", st, _verdict(len(wins) > len(both) / 2), ev)


def _claim_b(both, m, ts, config, why_missing) -> Claim:
    st = (
        "The LB PID's performance relative to the naive PID improves with more uncertainty "
        "(MSE ratio LB/naive lower in the disturbed scenarios than without disturbance)."
    )
    if why_missing:
        return Claim("b", st, NOT_TESTABLE, note=why_missing)
    ref = [s for s in both if not is_disturbed(s, config)]
    dist = [s for s in both if is_disturbed(s, config)]
    if not ref or not dist:
        return Claim(
            "b",
            st,
            NOT_TESTABLE,
            note=(
                "needs an undisturbed scenario (nominal) and at least one disturbed one with "
                f"both controllers; this run has {', '.join(both)}."
            ),
        )
    r0 = ref[0]  # with several undisturbed scenarios, the first is the reference
    ratio = {s: m(s, "lb", "mse") / m(s, "naive", "mse") for s in both}
    better = [s for s in dist if ratio[s] < ratio[r0]]
    hz = {s: match_horizon(ts, s) for s in [r0, *dist]}
    full = all(v is not None for v in hz.values())
    e2_ref = _e2_mean(ts, r0, "naive")
    ev = {
        "reference": r0,
        "disturbed": dist,
        "ratio": ratio,
        "better": better,
        "match_horizon": hz if full else None,
        "steps": len(e2_ref) - 1 if full and e2_ref is not None else None,
    }
    return Claim("b", st, _verdict(len(better) == len(dist)), ev)


def _claim_c(both, m, pair, why_missing) -> Claim:
    st = (
        f"Both controllers reach a similar state stability (here: within {SIMILAR_PP:g} "
        "percentage points in every scenario)."
    )
    if why_missing:
        return Claim("c", st, NOT_TESTABLE, note=why_missing)
    k = "state_stability_pct"
    d = {s: m(s, "lb", k) - m(s, "naive", k) for s in both}
    close = [s for s in both if abs(d[s]) <= SIMILAR_PP]
    ev = {"scenarios": both, k: pair(k, both), "difference": d, "close": close}
    return Claim("c", st, _verdict(len(close) == len(both)), ev)


def _claim_d(both, pair, why_missing) -> Claim:
    st = (
        "The naive PID always satisfies the parameter constraints and the LB PID does not "
        "(naive at 100 % on both checks, LB below 100 %)."
    )
    if why_missing:
        return Claim("d", st, NOT_TESTABLE, note=why_missing)
    pk = pair("param_stability_paper_pct", both)
    rk = pair("param_stability_rigorous_pct", both)
    naive_bad = [s for s in both if not (pk[s]["naive"] >= FULL_PCT and rk[s]["naive"] >= FULL_PCT)]
    lb_full = [s for s in both if min(pk[s]["lb"], rk[s]["lb"]) >= FULL_PCT]
    ev = {
        "scenarios": both,
        "paper_pct": pk,
        "rigorous_pct": rk,
        "naive_below_full": naive_bad,
        "lb_full": lb_full,
    }
    return Claim("d", st, _verdict(not naive_bad and not lb_full), ev)


def _claim_e(both, m, why_missing) -> Claim:
    st = (
        "State stability and parameter stability disagree for the LB PID (its state stability is "
        f"well above its parameter stability: here by more than {GAP_PP:g} percentage points, "
        "paper's check, in every scenario)."
    )
    if why_missing:
        return Claim("e", st, NOT_TESTABLE, note=why_missing)
    state = {s: m(s, "lb", "state_stability_pct") for s in both}
    paper = {s: m(s, "lb", "param_stability_paper_pct") for s in both}
    gap = {s: state[s] - paper[s] for s in both}
    wide = [s for s in both if gap[s] > GAP_PP]
    ev = {
        "scenarios": both,
        "state_pct": state,
        "paper_pct": paper,
        "rigorous_pct": {s: m(s, "lb", "param_stability_rigorous_pct") for s in both},
        "gap": gap,
        "wide": wide,
    }
    return Claim("e", st, _verdict(len(wide) == len(both)), ev)


def _claim_f(metrics, both, why_missing) -> Claim:
    st = (
        "Neither controller regulates depth (z) and yaw (psi), and the LB PID regulates more degrees "
        f"of freedom than the naive PID (here: a DOF is regulated when its mean |error| over the "
        f"last 10 % of the steps is below {REGULATED_TOL:g} m or rad, averaged over the episodes)."
    )
    have = [s for s in both if all("final_abs_error_per_dof" in metrics[s][c] for c in ("naive", "lb"))]
    if why_missing or not have:
        return Claim(
            "f",
            st,
            NOT_TESTABLE,
            note=why_missing
            or "needs the per-DOF final errors (final_abs_error_per_dof) of both controllers",
        )
    err = {
        s: {c: [float(e) for e in metrics[s][c]["final_abs_error_per_dof"]] for c in ("naive", "lb")}
        for s in have
    }
    reg = {s: {c: [d for d, e in zip(DOFS, err[s][c]) if e < REGULATED_TOL] for c in err[s]} for s in have}
    z_psi_bad = all("z" not in reg[s][c] and "psi" not in reg[s][c] for s in have for c in reg[s])
    more = all(len(reg[s]["lb"]) > len(reg[s]["naive"]) for s in have)
    ev = {
        "scenarios": have,
        "final_abs_error": err,
        "regulated": reg,
        "z_psi_unregulated": z_psi_bad,
        "lb_regulates_more": more,
    }
    return Claim("f", st, _verdict(z_psi_bad and more), ev)
