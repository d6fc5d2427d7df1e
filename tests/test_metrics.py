"""The metrics of an episode and their summary, on known answers (docs/training_and_evaluation.md §7)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from uuvpid.study.metrics import episode_metrics, running_pct, squared_error, summarize


def test_squared_error_and_mse_of_exponential_decay():
    dt, tau, e0, T = 0.05, 2.0, 0.8, 200
    t = np.arange(T + 1) * dt
    eta = np.zeros((2, T + 1, 6))
    eta[0, :, 0] = e0 * np.exp(-t / tau)  # surge error
    eta[1, :, 5] = e0 * np.exp(-t / tau)  # yaw error (small, no wrapping involved)
    e2 = squared_error(eta)
    np.testing.assert_allclose(e2[0], e0**2 * np.exp(-2 * t / tau) / 6, rtol=1e-12)
    np.testing.assert_allclose(e2[1], e2[0], rtol=1e-12)
    m = episode_metrics(eta)
    q = math.exp(-2 * dt / tau)
    mse = e0**2 / 6 * q * (1 - q**T) / (1 - q) / T  # mean over steps 1..T (t0 excluded)
    n = 20  # last 10 % of 200 steps
    final = e0**2 / 6 * q ** (T - n + 1) * (1 - q**n) / (1 - q) / n
    np.testing.assert_allclose(m["mse"], [mse, mse], rtol=1e-10)
    np.testing.assert_allclose(m["final_mse"], [final, final], rtol=1e-10)
    assert m["final_mse"][0] < m["mse"][0] / 10
    for k in ("state_stability_pct", "param_stability_paper_pct", "param_stability_rigorous_pct"):
        assert np.all(np.isnan(m[k])), k  # not given -> NaN


def test_squared_error_mixes_dofs_with_one_sixth():
    eta = np.array([[0.1, -0.2, 0.3, 0.01, -0.02, 0.4]])
    np.testing.assert_allclose(squared_error(eta), [np.sum(eta**2) / 6])
    assert squared_error(np.zeros((4, 6))).shape == (4,)


@pytest.mark.parametrize(
    "angle, expected",
    [
        (2 * np.pi + 0.1, 0.1),
        (-2 * np.pi - 0.1, -0.1),
        (4 * np.pi + 0.25, 0.25),
        (np.pi + 0.1, -(np.pi - 0.1)),
        (-np.pi - 0.1, np.pi - 0.1),
    ],
)
@pytest.mark.parametrize("dof", [3, 4, 5])
def test_angle_errors_are_wrapped(angle, expected, dof):
    eta = np.zeros((1, 6))
    eta[0, dof] = angle
    np.testing.assert_allclose(squared_error(eta), [expected**2 / 6], rtol=1e-9)


def test_positions_are_not_wrapped():
    eta = np.zeros((1, 6))
    eta[0, 0] = 2 * np.pi + 0.1
    np.testing.assert_allclose(squared_error(eta), [(2 * np.pi + 0.1) ** 2 / 6])


def test_state_stability_pct_counts_v_positive_and_decreasing():
    E, T = 2, 40
    eta = np.zeros((E, T + 1, 6))
    V = np.ones((E, T))
    V_dot = -np.ones((E, T))
    V_dot[0, [3, 7, 11, 30]] = 0.5  # V rises at 4 steps
    V_dot[1, 5] = 0.0  # not strictly decreasing
    V[1, 9] = 0.0  # V not positive
    V[1, 10] = -1.0
    m = episode_metrics(eta, V, V_dot)
    np.testing.assert_allclose(m["state_stability_pct"], [100 * 36 / 40, 100 * 37 / 40])


def test_running_pct_of_a_known_sequence():
    f = np.array([True, False, True, True, False, False, True, True])
    np.testing.assert_allclose(
        running_pct(f), 100 * np.array([1, 1 / 2, 2 / 3, 3 / 4, 3 / 5, 3 / 6, 4 / 7, 5 / 8])
    )
    both = running_pct(np.stack([f, ~f]))
    assert both.shape == (2, 8)
    np.testing.assert_allclose(both[0] + both[1], 100.0)
    assert running_pct(np.ones(5, bool))[-1] == 100.0 and running_pct(np.zeros(5, bool))[-1] == 0.0


def test_parameter_stability_percentages():
    E, T = 2, 10
    eta = np.zeros((E, T + 1, 6))
    paper_ok = np.ones((E, T), bool)
    paper_ok[0, :3] = False
    paper_ok[1, :] = False
    margins = np.ones((E, T, 5))
    margins[0, 2, 4] = -1e-3  # one constraint violated at one step
    margins[0, 5, 0] = 0.0  # a zero margin is not > 0
    margins[1, :5, 1] = -1.0
    margins[1, 6, :] = -1.0  # several at once still counts once
    m = episode_metrics(eta, paper_ok=paper_ok, margins=margins)
    np.testing.assert_allclose(m["param_stability_paper_pct"], [70.0, 0.0])
    np.testing.assert_allclose(m["param_stability_rigorous_pct"], [80.0, 40.0])


def test_summarize_mean_std_and_counts(metric_keys):
    ALL_KEYS = metric_keys.summary
    per = {
        "mse": np.array([1.0, 2.0, 3.0, 4.0]),
        "final_mse": np.array([0.1, 0.1, 0.1, 0.5]),
        "state_stability_pct": np.array([90.0, 100.0, 80.0, 70.0]),
        "param_stability_paper_pct": np.full(4, 100.0),
        "param_stability_rigorous_pct": np.array([0.0, 0.0, 50.0, 50.0]),
    }
    s = summarize(per, steps=300)
    assert set(s) == ALL_KEYS
    assert s["episodes"] == 4 and s["steps"] == 300
    assert s["mse"] == pytest.approx(2.5) and s["mse_std"] == pytest.approx(math.sqrt(1.25))  # ddof 0
    assert s["final_mse"] == pytest.approx(0.2)
    assert s["final_mse_std"] == pytest.approx(np.std(per["final_mse"]))
    assert s["state_stability_pct"] == pytest.approx(85.0)
    assert s["state_stability_pct_std"] == pytest.approx(math.sqrt(125.0))
    assert s["param_stability_paper_pct_std"] == 0.0
    assert s["param_stability_rigorous_pct"] == pytest.approx(25.0)
    assert all(isinstance(s[k], float) for k in ALL_KEYS - {"episodes", "steps", "mse_per_episode"})
    assert s["mse_per_episode"] == [1.0, 2.0, 3.0, 4.0]
    json.dumps(s)  # JSON-able
