"""Review follow-ups: Lyapunov diagnostics, Galilean invariance, input validation at the edges."""

import numpy as np
import pytest
from scipy.integrate import solve_ivp

import uuvpid
from uuvpid import load_vehicle
from uuvpid.config import load_config
from uuvpid.control.closed_loop import rollout
from uuvpid.control.controllers import LBPolicy, LyapunovPID
from uuvpid.control.lyapunov import gains_from_action, naive_gains, random_P
from uuvpid.physics.dynamics import state_derivative
from uuvpid.physics.kinematics import rotation
from uuvpid.physics.scenarios import Scenario, sample_episodes
from uuvpid.physics.vehicle import vehicle_from_dict


def test_lmin_P_and_Q_regression_values():
    """docs/lyapunov.md §7-§8: naive gains, rexrov2-simple, eta = 0: lmin(P) = 1.66e-4, lmin(Q) = 236."""
    v = load_vehicle("rexrov2-simple")
    ep = sample_episodes("nominal", 1, 3, v.n_thrusters, np.random.default_rng(0), eta0=np.zeros((1, 6)))
    r = rollout(v, LyapunovPID.naive().kernel(1), ep, log=2)
    assert r.lmin_PQ[0, 0, 0] == pytest.approx(1.66e-4, rel=0.01)
    assert r.lmin_PQ[0, 0, 1] == pytest.approx(236, rel=0.01)
    # with the paper's alpha (1.00001) Q is indefinite at eta = 0 (lmin(Q) = -792 at alpha = 1)
    rp = rollout(v, LyapunovPID.naive("paper").kernel(1), ep, log=2)
    assert rp.lmin_PQ[0, 0, 1] < -500


def test_lmin_P_matches_numpy_on_random_gains():
    v = load_vehicle("rexrov2")
    rng = np.random.default_rng(4)
    P = random_P(rng)
    pol = LBPolicy(rng.standard_normal(2918) * 0.3, P, deterministic=True)
    ep = sample_episodes("nominal", 1, 2, v.n_thrusters, rng)
    r = rollout(v, pol.kernel(1), ep, log=2)
    g = gains_from_action(v, ep.eta0[0], r.action[0, 0], P)  # true state = measured in nominal
    sym = lambda A: 0.5 * (A + A.T)  # noqa: E731
    a = float(g.alpha)
    Pm = np.block(
        [
            [np.linalg.inv(g.M_eta), a * np.eye(6), np.zeros((6, 6))],
            [a * np.eye(6), sym(g.kp), sym(g.ki)],
            [np.zeros((6, 6)), sym(g.ki), a * sym(g.ki)],
        ]
    )
    assert r.lmin_PQ[0, 0, 0] == pytest.approx(np.linalg.eigvalsh(sym(Pm))[0], rel=1e-8, abs=1e-10)


def test_a_constant_current_is_a_galilean_change_of_frame():
    """Fossen's Property 8.1: in a constant irrotational current the relative motion is that of still
    water, so positions differ by v_c t. Independent of the current formula in the code."""
    v = load_vehicle("rexrov2")
    vc = np.array([0.4, -0.3, 0.2])
    tau = np.array([300.0, -200, 100, 150, -120, 200])
    eta0 = np.array([0, 0, 0, 0.2, -0.1, 0.5])
    nu0 = np.array([0.1, 0.0, 0.0, 0.2, 0.1, 0.3])
    T = np.linspace(0, 20, 41)

    def f(t, y, cur):
        return np.concatenate(state_derivative(v, y[:6], y[6:], tau, current=cur))

    still = solve_ivp(
        f, (0, 20), np.r_[eta0, nu0], t_eval=T, args=(np.zeros(3),), rtol=1e-11, atol=1e-12, method="DOP853"
    )
    nu0c = nu0 + np.r_[rotation(eta0[3:]).T @ vc, np.zeros(3)]
    moving = solve_ivp(
        f, (0, 20), np.r_[eta0, nu0c], t_eval=T, args=(vc,), rtol=1e-11, atol=1e-12, method="DOP853"
    )
    np.testing.assert_allclose(moving.y[:3].T - np.outer(T, vc), still.y[:3].T, atol=1e-6)
    np.testing.assert_allclose(moving.y[3:6], still.y[3:6], atol=1e-6)


@pytest.mark.slow  # read-only broadcast inputs: three more compilations of the gain map (~8 s)
def test_gains_from_action_broadcasts_eta_and_action():
    v = load_vehicle("rexrov2")
    rng = np.random.default_rng(0)
    P = random_P(rng)
    eta = rng.uniform(-0.3, 0.3, (4, 6))
    a = rng.standard_normal(19)
    g = gains_from_action(v, eta, a, P)
    assert g.kp.shape == (4, 6, 6)
    for i in range(4):
        np.testing.assert_allclose(g.kp[i], gains_from_action(v, eta[i], a, P).kp, rtol=1e-13)
    g2 = gains_from_action(v, eta[0], rng.standard_normal((2, 3, 19)), P)
    assert g2.alpha.shape == (2, 3)
    assert naive_gains(v, np.zeros((2, 6))).kd.shape == (2, 6, 6)


def test_impossible_P_condition_is_an_error_not_a_hang():
    with pytest.raises(ValueError, match="P_max_cond"):
        random_P(np.random.default_rng(0), max_cond=1.0, max_draws=200)


@pytest.mark.parametrize(
    "bad",
    [
        {"actuator_sigma": -77},
        {"actuator_sigma": "x"},
        {"init_position": -3},
        {"sensor_sigma_position": True},
    ],
)
def test_scenario_values_are_validated(bad):
    with pytest.raises(ValueError):
        Scenario(name="s", **bad)
    with pytest.raises(ValueError, match="scenarios.nominal"):
        load_config("paper", {"scenarios": {"nominal": bad}})


def test_integer_scenario_values_are_accepted_as_floats():
    s = Scenario(name="s", actuator_sigma=77)
    assert s.actuator_sigma == 77.0 and isinstance(s.actuator_sigma, float)


def test_closed_loop_rejects_a_singular_initial_pitch_and_a_vehicle_without_thrusters():
    with pytest.raises(ValueError, match="pitch"):
        uuvpid.simulate_closed_loop("rexrov2", [0, 0, 0, 0, np.pi / 2, 0], steps=5)
    d = load_vehicle("rexrov2").to_dict()
    d.pop("thrusters")
    bare = vehicle_from_dict(d)
    with pytest.raises(ValueError, match="thrusters"):
        uuvpid.BatchSimulator(bare, 2)
    with pytest.raises(ValueError, match="thrusters"):
        uuvpid.simulate_closed_loop(bare, np.zeros(6), steps=5)


def test_policies_load_from_a_reproduce_style_run_dir(tmp_path):
    from dataclasses import replace

    from uuvpid.learning.train import load_policy, train

    cfg = load_config("quick")
    cfg = replace(cfg, train=replace(cfg.train, epochs=2))
    res = train(cfg, "lb", tmp_path / "train" / "lb")
    pol = load_policy(tmp_path)  # the run dir, not the policy file
    np.testing.assert_array_equal(pol.weights, res.policy.weights)
    tr = uuvpid.simulate_closed_loop("rexrov2", np.zeros(6), steps=5, controller=str(tmp_path))
    assert tr.eta.shape == (6, 6)


def test_resume_with_fewer_epochs_than_done_is_refused(tmp_path):
    from dataclasses import replace

    from uuvpid.learning.train import RunDirError, train

    cfg = load_config("quick")
    train(replace(cfg, train=replace(cfg.train, epochs=3)), "lb", tmp_path / "r")
    with pytest.raises(RunDirError, match="resume with --epochs >= 3"):
        train(replace(cfg, train=replace(cfg.train, epochs=2)), "lb", tmp_path / "r", resume=True)
