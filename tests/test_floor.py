"""The thrust-limited floor (uuvpid.study.floor): linearisation, discretisation, optimality, sanity."""

from dataclasses import replace

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.optimize import lsq_linear

from uuvpid.control.closed_loop import rollout
from uuvpid.control.controllers import LyapunovPID
from uuvpid.physics.dynamics import state_derivative
from uuvpid.physics.scenarios import SCENARIOS, sample_episodes
from uuvpid.physics.vehicle import load_vehicle, vehicle_from_dict
from uuvpid.study.floor import discretize, linearize_at_rest, thrust_floor
from uuvpid.study.metrics import episode_metrics

DT = 0.05


def _episodes(scenario, n, steps, seed=7):
    return sample_episodes(
        SCENARIOS[scenario], n, steps, 6, np.random.default_rng(np.random.SeedSequence([seed, 1])), DT
    )


def _scaled_thrust(vehicle, factor):
    """A copy of the vehicle with every thruster's max_thrust times ``factor``."""
    d = vehicle.to_dict()
    for t in d["thrusters"]:
        t["max_thrust"] *= factor
    return vehicle_from_dict(d, f"{vehicle.name} x{factor}")


def _discrete_model(vehicle, dt=DT):
    """Ad, Bd (thrust), Cd (the affine nu_dot term), built here from the public pieces."""
    A, B = linearize_at_rest(vehicle)
    n = B.shape[1]
    E6 = np.vstack([np.zeros((6, 6)), np.eye(6)])
    Ad, BC = discretize(A, np.hstack([B, E6]), dt)
    return Ad, BC[:, :n], BC[:, n:]


def _affine(vehicle, current):
    """c_k: nu_dot at rest with no thrust, for each step's current (..., 3) -> (..., 6)."""
    z = np.zeros(current.shape[:-1] + (6,))
    return state_derivative(vehicle, z, z, z, current)[1]


def _simulate_e2(vehicle, episodes, thrust, e):
    """Per-step 1/6 ||eta_k||^2, k = 1..H, of the linear model under ``thrust`` (H, n)."""
    Ad, Bd, Cd = _discrete_model(vehicle)
    H = thrust.shape[0]
    c = _affine(vehicle, episodes.current[e, :H])
    x = np.concatenate([episodes.eta0[e], episodes.nu0[e]])
    e2 = np.empty(H)
    for k in range(H):
        x = Ad @ x + Bd @ thrust[k] + Cd @ c[k]
        e2[k] = np.mean(x[:6] ** 2)
    return e2


def _stacked_problem(vehicle, episodes, e, H):
    """The floor's least-squares problem in physical units: eta (6H) = L f (nH) - b."""
    Ad, Bd, Cd = _discrete_model(vehicle)
    n = Bd.shape[1]
    L = np.zeros((6 * H, n * H))
    X = Bd.copy()
    for d in range(H):  # eta_{k+1} from f_j with k - j = d
        for j in range(H - d):
            L[6 * (j + d) : 6 * (j + d) + 6, n * j : n * j + n] = X[:6]
        X = Ad @ X
    c = _affine(vehicle, episodes.current[e, :H])
    x = np.concatenate([episodes.eta0[e], episodes.nu0[e]])
    free = np.empty((H, 6))
    for k in range(H):
        x = Ad @ x + Cd @ c[k]
        free[k] = x[:6]
    return L, -free.ravel()


@pytest.mark.parametrize("name", ["rexrov2", "rexrov2-simple"])
def test_linearisation_matches_central_differences(name):
    v = load_vehicle(name)
    A, B = linearize_at_rest(v)
    n = v.n_thrusters
    assert A.shape == (12, 12) and B.shape == (12, n)

    def f(x, thrust):
        tau = v.allocation @ thrust
        eta_dot, nu_dot = state_derivative(v, x[:6], x[6:], tau)
        return np.concatenate([eta_dot, nu_dot])

    def central(h):
        Afd = np.empty((12, 12))
        for j in range(12):
            dx = np.zeros(12)
            dx[j] = h
            Afd[:, j] = (f(dx, np.zeros(n)) - f(-dx, np.zeros(n))) / (2 * h)
        return Afd

    # The quadratic damping D_q |nu| nu is odd, so a central difference carries a bias D_q h that
    # is linear in h; Richardson extrapolation 2 D(h) - D(2h) removes it (the rest is O(h^2)).
    h = 1e-6
    Afd = 2 * central(h) - central(2 * h)
    np.testing.assert_allclose(Afd, A, rtol=1e-6, atol=1e-9)
    Bfd = np.empty((12, n))
    for j in range(n):
        df = np.zeros(n)
        df[j] = 1.0
        Bfd[:, j] = (f(np.zeros(12), df) - f(np.zeros(12), -df)) / 2.0
    np.testing.assert_allclose(Bfd, B, rtol=1e-6, atol=1e-12)


def test_zoh_discretisation_matches_solve_ivp():
    v = load_vehicle("rexrov2")
    A, B = linearize_at_rest(v)
    E6 = np.vstack([np.zeros((6, 6)), np.eye(6)])
    Ad, Bd, Cd = _discrete_model(v)
    rng = np.random.default_rng(3)
    x0 = rng.normal(size=12) * np.r_[np.full(6, 0.5), np.full(6, 0.2)]
    thrust = rng.uniform(-1000.0, 1000.0, v.n_thrusters)
    c = _affine(v, np.array([0.2, -0.1, 0.05]))  # buoyancy and current drag at rest
    sol = solve_ivp(
        lambda t, x: A @ x + B @ thrust + E6 @ c, (0.0, DT), x0, method="DOP853", rtol=1e-12, atol=1e-14
    )
    np.testing.assert_allclose(Ad @ x0 + Bd @ thrust + Cd @ c, sol.y[:, -1], rtol=1e-9, atol=1e-12)


def test_unconstrained_limit_equals_lstsq():
    v = _scaled_thrust(load_vehicle("rexrov2"), 1e6)
    ep = _episodes("actuator_noise_current", 2, 30)
    H = 30
    fl = thrust_floor(v, ep, horizon=H)
    for e in range(2):
        L, b = _stacked_problem(v, ep, e, H)
        f_ls = np.linalg.lstsq(L, b, rcond=None)[0].reshape(H, v.n_thrusters)
        scale = np.abs(f_ls).max()
        np.testing.assert_allclose(fl.thrust[e], f_ls, rtol=1e-6, atol=1e-6 * scale)
    # six thrusters, full-rank allocation: the stacked map is square and invertible, so without
    # limits the optimum is dead-beat (zero error) and the floor is purely a saturation effect
    assert np.all(fl.mse < 1e-20)


def test_thrust_within_bounds_and_e2_is_the_simulated_cost():
    v = load_vehicle("rexrov2")
    ep = _episodes("actuator_noise_current", 3, 120)
    fl = thrust_floor(v, ep)
    fmax = np.array([t.max_thrust for t in v.thrusters])
    assert fl.horizon == 120 and fl.steps == 120
    assert fl.thrust.shape == (3, 120, 6) and fl.e2.shape == (3, 120)
    assert np.all(np.abs(fl.thrust) <= fmax * (1 + 1e-12))
    for e in range(3):
        np.testing.assert_allclose(fl.e2[e], _simulate_e2(v, ep, fl.thrust[e], e), rtol=1e-9, atol=1e-15)
    np.testing.assert_allclose(fl.mse, fl.e2.sum(axis=1) / 120, rtol=1e-12)
    assert np.all(fl.mse_lower <= fl.mse) and np.all(fl.mse - fl.mse_lower <= 1e-6 * fl.mse)
    assert np.all((fl.saturated_pct > 0) & (fl.saturated_pct <= 100))
    assert fl.mean_mse == pytest.approx(float(np.mean(fl.mse)))


def test_clarabel_qp_matches_scipy_bvls_on_the_dense_problem():
    """Two solvers, two formulations: the sparse QP (Clarabel) and the dense box-constrained
    least squares (scipy's bvls) reach the same optimum."""
    v = load_vehicle("rexrov2")
    ep = _episodes("nominal", 1, 40, seed=11)
    fl = thrust_floor(v, ep)
    L, b = _stacked_problem(v, ep, 0, 40)
    fmax = np.tile([t.max_thrust for t in v.thrusters], 40)
    res = lsq_linear(L * fmax, b, bounds=(-1.0, 1.0), method="bvls", max_iter=20 * L.shape[1])
    exact = float(np.sum(res.fun**2) / 6.0 / 40)
    assert fl.mse_lower[0] <= exact * (1 + 1e-7)
    assert fl.mse[0] == pytest.approx(exact, rel=1e-6)


def test_floor_is_below_the_naive_pid_per_episode():
    v = load_vehicle("rexrov2")
    ep = _episodes("nominal", 3, 200)
    r = rollout(v, LyapunovPID.naive().kernel(3), ep, log=1)
    pid = episode_metrics(r.eta)["mse"]
    fl = thrust_floor(v, ep)
    assert np.all(fl.mse < pid), (fl.mse, pid)


def test_current_scenario_differs_from_nominal_only_through_the_current():
    v = load_vehicle("rexrov2")
    nom = _episodes("nominal", 3, 50)
    cur = _episodes("actuator_noise_current", 3, 50)
    np.testing.assert_array_equal(nom.eta0, cur.eta0)  # one stream: the same initial states
    f_cur = thrust_floor(v, cur)
    f_swapped = thrust_floor(v, replace(nom, current=cur.current))
    np.testing.assert_array_equal(f_cur.mse, f_swapped.mse)
    np.testing.assert_array_equal(f_cur.thrust, f_swapped.thrust)
    f_quiet = thrust_floor(v, replace(cur, actuator=np.zeros_like(cur.actuator)))
    np.testing.assert_array_equal(f_cur.mse, f_quiet.mse)  # actuator noise plays no part
    assert not np.allclose(f_cur.mse, thrust_floor(v, nom).mse, rtol=1e-6, atol=0)


def test_larger_thrust_limit_never_raises_the_floor():
    v = load_vehicle("rexrov2")
    ep = _episodes("actuator_noise_current", 3, 40)
    floors = [thrust_floor(_scaled_thrust(v, s), ep).mse for s in (0.5, 0.75, 1.0, 1.5)]
    for lo, hi in zip(floors[1:], floors[:-1]):
        assert np.all(lo <= hi * (1 + 1e-9))
    assert np.all(floors[-1] < floors[0])


def test_invalid_arguments_are_named():
    v = load_vehicle("rexrov2")
    ep = _episodes("nominal", 1, 20)
    d = v.to_dict()
    del d["thrusters"]
    with pytest.raises(ValueError, match="thrusters"):
        thrust_floor(vehicle_from_dict(d), ep)
    with pytest.raises(ValueError, match="vehicle"):
        thrust_floor("no-such-vehicle", ep)
    with pytest.raises(ValueError, match="steps"):
        thrust_floor(v, ep, steps=0)
    with pytest.raises(ValueError, match="steps"):
        thrust_floor(v, ep, steps=21)
    with pytest.raises(ValueError, match="horizon"):
        thrust_floor(v, ep, horizon=0)
    with pytest.raises(ValueError, match="dt"):
        thrust_floor(v, ep, dt=-0.05)
    with pytest.raises(ValueError, match="episodes"):
        thrust_floor(v, object())
    with pytest.raises(ValueError, match="episodes"):
        thrust_floor(v, replace(ep, nu0=np.zeros((2, 6))))
    with pytest.raises(ValueError, match="dt"):
        discretize(np.zeros((2, 2)), np.zeros((2, 1)), 0.0)
