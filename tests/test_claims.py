"""The claim verdicts (uuvpid.study.claims) on small synthetic metrics, the report that renders
them, and the table helper (uuvpid.study.tables)."""

from __future__ import annotations

import copy
import json
import math
from types import SimpleNamespace

import numpy as np
import pytest

from uuvpid.study import claims, report
from uuvpid.study.claims import (
    FULL_PCT,
    GAP_PP,
    MATCH_FACTOR,
    NOT_REPRODUCED,
    NOT_TESTABLE,
    REGULATED_TOL,
    REPRODUCED,
    SIMILAR_PP,
    Claim,
    evaluate_claims,
    is_disturbed,
    match_horizon,
)
from uuvpid.study.tables import fmt, fmt_pm, fmt_spread, markdown_table

SCENARIOS = ("nominal", "sensor_noise", "actuator_noise_current")


def _m(mse, state, paper, rigorous, final_mse=1e-4, dof=None):
    d = {
        "mse": mse,
        "final_mse": final_mse,
        "state_stability_pct": state,
        "param_stability_paper_pct": paper,
        "param_stability_rigorous_pct": rigorous,
    }
    if dof is not None:
        d["final_abs_error_per_dof"] = list(dof)
    return d


def metrics() -> dict:
    """Every claim (a)-(e) reproduced, (f) not testable (no per-DOF errors).

    MSE LB/naive: 2.0 nominal, 1.5 and 1.25 disturbed; state stability naive 95 vs LB 90;
    parameter stability naive 100/100 vs LB 30/10 (gap 90 - 30 = 60 points).
    """
    naive_mse = {"nominal": 0.01, "sensor_noise": 0.02, "actuator_noise_current": 0.04}
    ratio = {"nominal": 2.0, "sensor_noise": 1.5, "actuator_noise_current": 1.25}
    return {
        s: {
            "naive": _m(naive_mse[s], 95.0, 100.0, 100.0),
            "lb": _m(ratio[s] * naive_mse[s], 90.0, 30.0, 10.0),
        }
        for s in SCENARIOS
    }


def verdicts(met, ts=None, config=None) -> dict:
    return {c.key: c.verdict for c in evaluate_claims(met, ts, config)}


def by_key(met, ts=None, config=None) -> dict:
    return {c.key: c for c in evaluate_claims(met, ts, config)}


def _set(met, controller, key, value, scenarios=SCENARIOS):
    for s in scenarios:
        met[s][controller][key] = value
    return met


# ------------------------------------------------------------------------------------- the claims
def test_baseline_verdicts_and_order():
    cl = evaluate_claims(metrics())
    assert [c.key for c in cl] == list("abcdef")
    assert [c.verdict for c in cl] == [REPRODUCED] * 5 + [NOT_TESTABLE]
    assert all(isinstance(c, Claim) and c.statement for c in cl)
    assert all(c.note == "" and c.evidence for c in cl[:5])
    assert "final_abs_error_per_dof" in cl[5].note and cl[5].evidence == {}


def test_claim_is_frozen_and_evidence_is_plain_data():
    cl = evaluate_claims(metrics())
    with pytest.raises(AttributeError):
        cl[0].verdict = NOT_REPRODUCED
    json.dumps([c.evidence for c in cl])  # plain str / float / list / dict
    hash(cl[0])  # the evidence dict does not take part in the hash


def test_evidence_holds_the_numbers_behind_the_verdicts():
    met = metrics()
    c = by_key(met)
    assert c["a"].evidence["ratio"] == pytest.approx(
        {"nominal": 2.0, "sensor_noise": 1.5, "actuator_noise_current": 1.25}
    )
    assert c["a"].evidence["naive_wins"] == list(SCENARIOS)
    assert c["a"].evidence["mse"]["sensor_noise"] == pytest.approx({"naive": 0.02, "lb": 0.03})
    assert c["b"].evidence["reference"] == "nominal"
    assert c["b"].evidence["disturbed"] == c["b"].evidence["better"] == list(SCENARIOS[1:])
    assert c["b"].evidence["match_horizon"] is None  # no time series
    assert c["c"].evidence["difference"] == {s: -5.0 for s in SCENARIOS}
    assert c["d"].evidence["naive_below_full"] == [] and c["d"].evidence["lb_full"] == []
    assert c["e"].evidence["gap"] == {s: 60.0 for s in SCENARIOS}


def test_a_needs_a_strict_majority():
    met = metrics()
    met["nominal"]["lb"]["mse"] = 0.5 * met["nominal"]["naive"]["mse"]  # naive wins 2 of 3
    assert verdicts(met)["a"] == REPRODUCED
    met["sensor_noise"]["lb"]["mse"] = met["sensor_noise"]["naive"]["mse"]  # a tie is not a win: 1 of 3
    assert verdicts(met)["a"] == NOT_REPRODUCED
    two = {s: met[s] for s in ("nominal", "actuator_noise_current")}  # 1 of 2 is no majority
    assert verdicts(two)["a"] == NOT_REPRODUCED


def test_b_ratio_must_be_strictly_lower_in_every_disturbed_scenario():
    met = metrics()
    met["sensor_noise"]["lb"]["mse"] = 2.0 * met["sensor_noise"]["naive"]["mse"]  # equal to nominal's 2.0
    c = by_key(met)["b"]
    assert c.verdict == NOT_REPRODUCED and c.evidence["better"] == ["actuator_noise_current"]
    met["sensor_noise"]["lb"]["mse"] = 1.999 * met["sensor_noise"]["naive"]["mse"]
    assert verdicts(met)["b"] == REPRODUCED


def test_b_not_testable_without_a_reference_or_a_disturbed_scenario():
    met = metrics()
    disturbed_only = {s: met[s] for s in SCENARIOS[1:]}
    c = by_key(disturbed_only)["b"]
    assert c.verdict == NOT_TESTABLE and "undisturbed" in c.note and c.evidence == {}
    assert verdicts({"nominal": met["nominal"]})["b"] == NOT_TESTABLE


def test_b_uses_the_config_to_tell_disturbed_scenarios():
    from dataclasses import replace

    from uuvpid.physics.scenarios import get_scenario

    calm = get_scenario("nominal")
    # actuator noise given only relative to the thruster limits still counts as a disturbance
    noisy = replace(calm, actuator_sigma=0.0, actuator_sigma_fraction=0.05)
    cfg = SimpleNamespace(scenarios={"calm": calm, "nominal": noisy})
    assert not is_disturbed("calm", cfg) and is_disturbed("calm")  # by name without a config
    assert is_disturbed("nominal", cfg) and not is_disturbed("nominal")
    met = metrics()
    renamed = {"calm": met["nominal"], "sensor_noise": met["sensor_noise"]}
    assert verdicts(renamed)["b"] == NOT_TESTABLE  # no scenario named nominal: every one is disturbed
    assert by_key(renamed, config=cfg)["b"].evidence["reference"] == "calm"


@pytest.mark.parametrize(
    "diff, verdict",
    [(SIMILAR_PP, REPRODUCED), (SIMILAR_PP + 0.01, NOT_REPRODUCED), (-SIMILAR_PP - 0.01, NOT_REPRODUCED)],
)
def test_c_similar_state_stability_threshold(diff, verdict):
    met = _set(metrics(), "lb", "state_stability_pct", 50.0)
    met = _set(met, "naive", "state_stability_pct", 50.0 - diff, SCENARIOS[1:2])
    met = _set(met, "naive", "state_stability_pct", 50.0, (SCENARIOS[0], SCENARIOS[2]))
    c = by_key(met)["c"]
    assert c.verdict == verdict
    assert c.evidence["close"] == (list(SCENARIOS) if verdict == REPRODUCED else [SCENARIOS[0], SCENARIOS[2]])


@pytest.mark.parametrize(
    "controller, key, value, verdict",
    [
        ("naive", "param_stability_rigorous_pct", 100.0 - 1e-12, REPRODUCED),  # rounding of a mean of flags
        ("naive", "param_stability_rigorous_pct", 99.9, NOT_REPRODUCED),
        ("naive", "param_stability_paper_pct", 99.9, NOT_REPRODUCED),
        ("lb", "param_stability_paper_pct", 100.0, REPRODUCED),  # LB below 100 % on the rigorous check
        ("lb", "param_stability_rigorous_pct", 100.0, REPRODUCED),  # ... or on the paper's
    ],
)
def test_d_full_parameter_stability(controller, key, value, verdict):
    met = _set(metrics(), controller, key, value, SCENARIOS[:1])
    assert verdicts(met)["d"] == verdict
    assert 100.0 - 1e-12 >= FULL_PCT > 99.9


def test_d_fails_when_lb_is_full_on_both_checks():
    met = _set(
        _set(metrics(), "lb", "param_stability_paper_pct", 100.0, SCENARIOS[:1]),
        "lb",
        "param_stability_rigorous_pct",
        100.0,
        SCENARIOS[:1],
    )
    c = by_key(met)["d"]
    assert c.verdict == NOT_REPRODUCED and c.evidence["lb_full"] == ["nominal"]


@pytest.mark.parametrize("gap, verdict", [(GAP_PP, NOT_REPRODUCED), (GAP_PP + 0.01, REPRODUCED)])
def test_e_gap_threshold(gap, verdict):
    met = _set(metrics(), "lb", "state_stability_pct", 50.0)
    met = _set(met, "lb", "param_stability_paper_pct", 50.0 - gap)
    assert verdicts(met)["e"] == verdict


def _dof(met, naive, lb):
    for s in SCENARIOS:
        met[s]["naive"]["final_abs_error_per_dof"] = list(naive)
        met[s]["lb"]["final_abs_error_per_dof"] = list(lb)
    return met


def test_f_regulated_dofs_and_the_tolerance():
    lo, at, big = 0.5 * REGULATED_TOL, REGULATED_TOL, 10 * REGULATED_TOL  # "below" is strict
    met = _dof(metrics(), naive=[lo, lo, big, at, lo, big], lb=[lo, lo, big, lo, lo, big])
    c = by_key(met)["f"]
    assert c.verdict == REPRODUCED  # z, psi unregulated by both; LB regulates phi too
    assert c.evidence["regulated"]["nominal"] == {
        "naive": ["x", "y", "theta"],
        "lb": ["x", "y", "phi", "theta"],
    }
    assert c.evidence["z_psi_unregulated"] and c.evidence["lb_regulates_more"]
    met = _dof(metrics(), naive=[lo, lo, big, lo, lo, big], lb=[lo, lo, lo, lo, lo, big])
    c = by_key(met)["f"]
    assert c.verdict == NOT_REPRODUCED and not c.evidence["z_psi_unregulated"]  # LB regulates depth
    met = _dof(metrics(), naive=[lo, lo, big, lo, lo, big], lb=[lo, lo, big, lo, big, big])
    c = by_key(met)["f"]
    assert c.verdict == NOT_REPRODUCED and not c.evidence["lb_regulates_more"]


def test_f_not_testable_when_one_controller_lacks_per_dof_errors():
    met = _dof(metrics(), naive=[0.0] * 6, lb=[0.0] * 6)
    for s in SCENARIOS:
        del met[s]["lb"]["final_abs_error_per_dof"]
    assert verdicts(met)["f"] == NOT_TESTABLE


def test_every_claim_not_testable_without_both_controllers():
    met = metrics()
    cl = evaluate_claims({s: {"naive": p["naive"]} for s, p in met.items()})
    assert {c.verdict for c in cl} == {NOT_TESTABLE}
    assert all("`naive`" in c.note and c.evidence == {} for c in cl)
    assert "nothing" in evaluate_claims({})[0].note


def test_nan_metrics_do_not_count_as_wins():
    met = _set(metrics(), "naive", "mse", float("nan"))  # every naive episode diverged
    c = by_key(met)["a"]
    assert c.verdict == NOT_REPRODUCED and c.evidence["naive_wins"] == []
    assert all(math.isnan(r) for r in c.evidence["ratio"].values())


def _ts(T: int, part: dict) -> dict:
    """Time series in which the LB PID's squared error is 1.5x the naive PID's up to step
    part[s] - 1, then 3x (the naive error is constant, x only)."""
    out = {}
    for s, k in part.items():
        nv = np.zeros((2, T + 1, 6))
        nv[..., 0] = 1.0
        lb = nv.copy()
        lb[..., 0] = np.sqrt(1.5)
        lb[:, k:, 0] = np.sqrt(3.0)
        out[f"{s}__naive"], out[f"{s}__lb"] = {"eta": nv}, {"eta": lb}
    return out


def test_match_horizon_supports_b_but_never_decides_it():
    assert 1.5 < MATCH_FACTOR < 3.0
    T = 20
    ts = _ts(T, {"nominal": 5, "sensor_noise": 12, "actuator_noise_current": T + 1})
    assert match_horizon(ts, "nominal") == 5 and match_horizon(ts, "actuator_noise_current") == T + 1
    assert match_horizon(ts, "missing") is None and match_horizon(None, "nominal") is None
    c = by_key(metrics(), ts)["b"]
    assert c.evidence["match_horizon"] == {"nominal": 5, "sensor_noise": 12, "actuator_noise_current": T + 1}
    assert c.evidence["steps"] == T
    assert verdicts(metrics(), ts) == verdicts(metrics())
    del ts["sensor_noise__lb"]  # one scenario without time series: no supporting detail at all
    assert by_key(metrics(), ts)["b"].evidence["match_horizon"] is None


# ------------------------------------------------------------------------------------- the report
def _report(tmp_path, met) -> str:
    (tmp_path / "metrics.json").write_text(json.dumps(met))
    return report.write_report(tmp_path).read_text()


def test_report_reexports_the_claims_api():
    for name in (
        "Claim",
        "evaluate_claims",
        "REPRODUCED",
        "NOT_REPRODUCED",
        "NOT_TESTABLE",
        "SIMILAR_PP",
        "GAP_PP",
    ):
        assert getattr(report, name) is getattr(claims, name)


def test_report_writes_every_claim_as_decided(tmp_path):
    met = metrics()
    met["sensor_noise"]["lb"]["state_stability_pct"] = 50.0  # (c) not reproduced
    text = _report(tmp_path, met)
    cl = evaluate_claims(met)
    assert [c.verdict for c in cl] == [
        REPRODUCED,
        REPRODUCED,
        NOT_REPRODUCED,
        REPRODUCED,
        REPRODUCED,
        NOT_TESTABLE,
    ]
    for c in cl:
        head = f"**({c.key}) {c.statement}** — *{c.verdict}*."
        assert text.count(head) == 1
        body = text.split(head, 1)[1].split("\n\n")[1]
        assert body == report.render_claim(c)[2]
    assert f"\n\n{cl[5].note}\n\n" in text  # a claim that is not testable shows why
    # the evidence's numbers, formatted: ratio LB/naive and the state stabilities of (c)
    assert "(LB/naive = 2.000x; final MSE 0.0001 vs 0.0001)" in text
    assert "sensor_noise: 95.0 % vs 50.0 % (difference -45.0 points)" in text
    assert f"within {SIMILAR_PP:g} percentage points" in text and f"more than {GAP_PP:g} points" in text


def test_report_renders_claims_without_recomputing_them(tmp_path, monkeypatch):
    ev = {
        "scenarios": ["nominal"],
        "naive_wins": [],
        "mse": {"nominal": {"naive": 1.0, "lb": 0.5}},
        "final_mse": {"nominal": {"naive": 0.1, "lb": float("nan")}},
        "ratio": {"nominal": 0.5},
    }
    fake = [
        Claim("a", "A claim.", NOT_REPRODUCED, ev),
        Claim("b", "B claim.", NOT_TESTABLE, note="needs something else."),
    ]
    monkeypatch.setattr(report, "evaluate_claims", lambda *a, **k: fake)
    text = _report(tmp_path, metrics())
    assert "**(a) A claim.** — *not reproduced*." in text
    assert (
        "The naive PID has the lower MSE in 0 of 1 scenarios (criterion: a majority). nominal: naive 1 "
        "vs LB 0.5 (LB/naive = 0.500x; final MSE 0.1 vs n/a)."
    ) in text
    assert "**(b) B claim.** — *not testable here*.\n\nneeds something else.\n" in text
    assert "**(c)" not in text


def test_report_renders_the_match_horizon_and_never():
    T = 20
    ts = _ts(T, {"nominal": 5, "sensor_noise": 12, "actuator_noise_current": T + 1})
    (b,) = [c for c in evaluate_claims(metrics(), ts) if c.key == "b"]
    txt = report.render_claim(b)[2]
    assert txt.endswith(
        f"exceeds {MATCH_FACTOR:g}x the naive PID's at step 5 (nominal), 12 (sensor_noise), "
        f"never within {T} (actuator_noise_current)."
    )
    assert "lower than in nominal in 2 of 2 disturbed scenarios (criterion: all)" in txt


def test_report_renders_claims_d_and_f_remarks():
    met = _dof(metrics(), naive=[0.0, 0.0, 0.001, 0.0, 0.0, 1.0], lb=[0.0] * 6)
    met["nominal"]["naive"]["param_stability_rigorous_pct"] = 90.0
    c = by_key(met)
    d, f = report.render_claim(c["d"])[2], report.render_claim(c["f"])[2]
    assert d.endswith("The naive PID falls below 100 % in nominal.")
    assert "nominal: naive x, y, z, phi, theta vs LB x, y, z, phi, theta, psi (z: 0.001 m vs 0 m" in f
    assert "At least one controller regulates depth or yaw" in f and "The LB PID regulates more DOFs" in f


# ------------------------------------------------------------------------------------- the tables
def test_markdown_table_layout():
    t = markdown_table(["a", "b", "c"], [[1, "x", ""], ["", 2.5, "z"]])
    assert t == "| a | b | c |\n|---|---|---|\n| 1 | x | |\n| | 2.5 | z |"
    assert markdown_table(["a", "b"], [], align=["l", "r"]) == "| a | b |\n|:---|---:|"
    assert markdown_table(["a"], [["x"]], align=["c"]).splitlines()[1] == "|:---:|"


def test_markdown_table_rejects_ragged_input():
    with pytest.raises(ValueError, match=r"rows\[1\]"):
        markdown_table(["a", "b"], [["1", "2"], ["3"]])
    with pytest.raises(ValueError, match="align"):
        markdown_table(["a", "b"], [], align=["l"])
    with pytest.raises(ValueError, match="align"):
        markdown_table(["a"], [], align=["x"])


def test_number_formats():
    assert fmt(0.0123456) == "0.0123" and fmt(2.0, ".1f") == "2.0"
    assert fmt(None) == fmt(float("nan")) == fmt(float("inf")) == "n/a"
    assert fmt_pm(1.25, 0.5, ".1f") == "1.2 ± 0.5"
    assert fmt_pm(1.0, float("nan"), ".1f") == "1.0 ± n/a" and fmt_pm(None, 1.0, ".1f") == "n/a"
    assert fmt_spread(2.0, 1.0, 1.0, 3.0, ".3g") == "2 ± 1 [1, 3]"
    assert fmt_spread(float("nan"), 0.0, float("nan"), 1.0, ".1f") == "n/a [n/a, 1.0]"


def test_seeds_markdown_uses_the_table_helper(tmp_path):
    from uuvpid.study.metrics import METRIC_KEYS
    from uuvpid.study.seeds import _write_md, summarize_seeds

    assert METRIC_KEYS[0] == "mse" and METRIC_KEYS[2] == "state_stability_pct"
    per_seed = {
        str(i): {
            "nominal": {c: {k: float(i + j) for j, k in enumerate(METRIC_KEYS)} for c in ("lb", "naive")}
        }
        for i in range(2)
    }
    _write_md(
        tmp_path,
        {
            "seeds": [0, 1],
            "evaluation_seed": 0,
            "wall_s": 3.0,
            "summary": summarize_seeds(copy.deepcopy(per_seed)),
        },
    )
    text = (tmp_path / "seeds.md").read_text()
    assert (
        "| controller | MSE | state stability [%] | parameter stability, paper [%] | rigorous [%] |\n"
        "|---|---|---|---|---|\n| `naive` | 0.5 ± 0.707 [0, 1] | 2.5 ± 0.7 [2.0, 3.0] |"
    ) in text
    assert text.index("| `naive` |") < text.index("| `lb` |")  # registry order, not dict order
