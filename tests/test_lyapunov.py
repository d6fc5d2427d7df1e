"""The Lyapunov gain map, V, V_dot, the constraint margins and the naive PID in closed loop.

Reference: docs/lyapunov.md (§4 V_dot, §5 margins, §6 alpha, §2.2 dM_eta, §8 the
naive-PID regression numbers, §9 decisions). Every independent formula here is written with numpy
and the slow scalar reference of the plant (tests/reference_scalar.py); none of it calls the
compiled kernels it checks.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

import reference_scalar as ref
from uuvpid import load_vehicle, simulate_closed_loop
from uuvpid.control.closed_loop import rollout
from uuvpid.control.controllers import LyapunovPID
from uuvpid.control.lyapunov import (
    constraint_margins,
    gains_from_action,
    lyapunov_derivative,
    lyapunov_function,
    mass_matrix_ned,
    mass_matrix_ned_derivatives,
    naive_gains,
    naive_matrices,
    random_P,
)
from uuvpid.physics.dynamics import state_derivative
from uuvpid.physics.scenarios import sample_episodes
from uuvpid.physics.simulator import CONTROL_DT

DT = CONTROL_DT
SIMPLE_DIAG_M = np.array([2562.87, 3062.87, 5362.87, 1025.39, 1594.20, 891.23])
SIMPLE_DIAG_D = np.array([70.0, 70.0, 700.0, 200.0, 300.0, 100.0])


@pytest.fixture(scope="module")
def rexrov2():
    return load_vehicle("rexrov2")


@pytest.fixture(scope="module")
def simple():
    return load_vehicle("rexrov2-simple")


# ---------------------------------------------------------------------------------------------
# independent numpy helpers


def sym(A):
    return 0.5 * (A + np.swapaxes(A, -1, -2))


def J_np(eta):
    return np.array(ref.jacobian(list(map(float, eta))))


def Jinv_np(eta):
    return np.array(ref.jacobian_inv(list(map(float, eta))))


def wrap_np(a):
    return np.array([ref.wrap(x) for x in np.atleast_1d(a)])


def eta_tilde_np(eta):
    return np.concatenate([eta[:3], wrap_np(eta[3:])])


def random_state(rng, angle=0.45):
    eta = np.concatenate([rng.uniform(-2, 2, 3), rng.uniform(-angle, angle, 2), rng.uniform(-3.0, 3.0, 1)])
    nu = np.concatenate([rng.uniform(-0.5, 0.5, 3), rng.uniform(-0.2, 0.2, 3)])
    integral = rng.uniform(-3.0, 3.0, 6)
    return eta, nu, integral


def g_np(vehicle, eta):
    return np.array(ref.restoring(vehicle, list(map(float, eta))))


def control_law_np(model, eta, nu, integral, gains):
    """tau = g(eta) + J^T [kp e + ki I - kd eta_dot], e = -wrap(eta) (docs/lyapunov.md §1), numpy only."""
    J = J_np(eta)
    e = -eta_tilde_np(eta)
    return g_np(model, eta) + J.T @ (gains.kp @ e + gains.ki @ integral - gains.kd @ (J @ nu))


def P_form_V(M, eta, nu, integral, gains):
    """1/2 x_L^T P x_L with x_L = [p, eta_tilde, z], P of docs/lyapunov.md §3.2 / §9 (numpy)."""
    Ji = Jinv_np(eta)
    M_eta = Ji.T @ M @ Ji
    p = Ji.T @ M @ nu
    z = -np.asarray(integral)
    a = float(gains.alpha)
    I6, Z6 = np.eye(6), np.zeros((6, 6))
    P = np.block(
        [[np.linalg.inv(M_eta), a * I6, Z6], [a * I6, gains.kp, gains.ki], [Z6, gains.ki, a * gains.ki]]
    )
    x = np.concatenate([p, eta_tilde_np(eta), z])
    return 0.5 * x @ P @ x, P


def random_actions(rng, n, mean=0.5, sd=0.5):
    return rng.normal(mean, sd, (n, 19))


# ---------------------------------------------------------------------------------------------
# §5 regression values of the naive PID (rexrov2-simple, eta = 0)


def test_naive_alpha_regression():
    g = naive_gains("rexrov2-simple", np.zeros(6))
    assert float(g.alpha) == pytest.approx(0.333351, abs=2e-6)
    gp = naive_gains("rexrov2-simple", np.zeros(6), alpha_mode="paper")
    assert float(gp.alpha) == pytest.approx(1.00001, abs=1e-8)


def test_naive_gain_matrices_regression(simple):
    g = naive_gains("rexrov2-simple", np.zeros(6))
    M = simple.M
    np.testing.assert_allclose(np.diag(M), SIMPLE_DIAG_M, atol=1e-9)
    off = 1e-5 * (np.ones((6, 6)) - np.eye(6))
    np.testing.assert_allclose(g.M_eta, M, atol=1e-9)  # J = I at eta = 0
    np.testing.assert_allclose(g.S, 0.0, atol=1e-12)
    np.testing.assert_allclose(g.kd, M + 0.5 * np.eye(6) + off, atol=1e-9)
    np.testing.assert_allclose(g.ki, 0.5 * np.eye(6) + off, atol=1e-12)
    np.testing.assert_allclose(
        np.diag(g.kp), [2566.87, 3066.87, 5366.87, 1029.39, 1598.20, 895.23], atol=5e-3
    )
    # kp = kd + (2/alpha) ki + M3 exactly
    np.testing.assert_allclose(g.kp, g.kd + (2.0 / g.alpha) * g.ki + naive_matrices()[2], rtol=1e-13)
    np.testing.assert_allclose(g.kp, M + 4.0 * np.eye(6), atol=5e-3)
    for m in (g.M1, g.M2, g.M3):
        np.testing.assert_array_equal(m, naive_matrices()[0])


def test_naive_margins_regression():
    c = constraint_margins(naive_gains("rexrov2-simple", np.zeros(6)))
    np.testing.assert_allclose(c, [0.49999, 0.49999, 0.49999, 0.0268, 0.3334], atol=1e-4)
    assert np.all(c > 0)
    cp = constraint_margins(naive_gains("rexrov2-simple", np.zeros(6), alpha_mode="paper"))
    np.testing.assert_allclose(cp[:3], 0.49999, atol=1e-8)
    assert cp[3] < 0  # the paper's alpha sits beyond the 4th constraint (§4)
    assert cp[3] == pytest.approx(-5363, rel=1e-3)
    assert cp[4] == pytest.approx(1.00001)


def test_alpha_is_the_c4_boundary_times_exp_minus_eps(simple):
    """alpha* (eps = 0) makes c4 = 0 exactly; eps > 0 keeps it positive, eps < 0 violates it."""
    rng = np.random.default_rng(11)
    P = random_P(np.random.default_rng(0))
    for _ in range(5):
        eta, _, _ = random_state(rng)
        a = np.abs(random_actions(rng, 1))[0]
        a[18] = 0.0
        c0 = constraint_margins(gains_from_action(simple, eta, a, P))
        assert abs(c0[3]) < 1e-7 * np.max(np.abs(gains_from_action(simple, eta, a, P).kd))
        a[18] = 0.05
        assert constraint_margins(gains_from_action(simple, eta, a, P))[3] > 0
        a[18] = -0.05
        assert constraint_margins(gains_from_action(simple, eta, a, P))[3] < 0


def test_closed_loop_poles_at_origin(simple):
    """Linearised loop at eta = 0, state [nu, eta, z]; g cancelled by the feed-forward (§5.2)."""
    g = naive_gains(simple, np.zeros(6))
    M, D = simple.M, simple.D_lin
    np.testing.assert_allclose(np.diag(D), SIMPLE_DIAG_D)
    Mi = np.linalg.inv(M)
    I6, Z6 = np.eye(6), np.zeros((6, 6))
    # M nu_dot = -D nu - kd nu - kp eta - ki z  (J = I, quadratic damping and C vanish to 1st order)
    A = np.block([[-Mi @ (D + g.kd), -Mi @ g.kp, -Mi @ g.ki], [I6, Z6, Z6], [Z6, I6, Z6]])
    ev = np.linalg.eigvals(A)
    assert np.max(ev.real) < 0
    assert np.max(ev.real) == pytest.approx(-9.3e-5, rel=0.02)
    osc = ev[ev.imag > 1e-6]
    real = np.sort(ev[np.abs(ev.imag) <= 1e-6].real)
    assert osc.size == 6 and real.size == 6
    wn = np.abs(osc)
    zeta = -osc.real / wn
    order = np.argsort(wn)
    # §5.2 per-DOF table (surge, sway, heave, roll, pitch, yaw), sorted by wn
    table = {
        "surge": (1.0007, 0.513, -1.9e-4),
        "sway": (1.0006, 0.511, -1.6e-4),
        "heave": (1.0003, 0.565, -9.3e-5),
        "roll": (1.0017, 0.597, -4.9e-4),
        "pitch": (1.0011, 0.594, -3.1e-4),
        "yaw": (1.0019, 0.555, -5.6e-4),
    }
    tw = np.array(sorted(v[0] for v in table.values()))
    tz = np.array([v[1] for v in sorted(table.values())])
    np.testing.assert_allclose(wn[order], tw, atol=2e-4)
    np.testing.assert_allclose(zeta[order], tz, atol=4e-3)
    assert np.all((zeta > 0.51) & (zeta < 0.60))
    assert np.all(np.abs(wn - 1.0) < 3e-3)
    np.testing.assert_allclose(real, np.sort([v[2] for v in table.values()]), rtol=0.05)
    # the per-DOF cubics m s^3 + (d + kd) s^2 + kp s + ki of the table itself
    for i, (w_t, z_t, p_t) in enumerate(table.values()):
        r = np.roots([M[i, i], D[i, i] + g.kd[i, i], g.kp[i, i], g.ki[i, i]])
        c = r[np.abs(r.imag) > 0][0]
        assert abs(c) == pytest.approx(w_t, abs=1.5e-4)
        assert -c.real / abs(c) == pytest.approx(z_t, abs=1.5e-3)
        assert r[np.abs(r.imag) == 0].real[0] == pytest.approx(p_t, rel=0.05)


# ---------------------------------------------------------------------------------------------
# M_eta and its derivatives


@pytest.mark.parametrize("name", ["rexrov2", "rexrov2-simple"])
def test_mass_matrix_ned_matches_numpy(name):
    v = load_vehicle(name)
    rng = np.random.default_rng(3)
    etas = np.array([random_state(rng)[0] for _ in range(10)])
    Me = mass_matrix_ned(v, etas)
    for k, eta in enumerate(etas):
        Ji = Jinv_np(eta)
        np.testing.assert_allclose(Me[k], Ji.T @ v.M @ Ji, rtol=1e-12, atol=1e-9)


@pytest.mark.parametrize("name", ["rexrov2", "rexrov2-simple"])
def test_mass_matrix_ned_derivatives_vs_central_fd(name):
    v = load_vehicle(name)
    rng = np.random.default_rng(4)
    h = 1e-6
    for _ in range(8):
        eta = random_state(rng, angle=1.2)[0]
        dM = mass_matrix_ned_derivatives(v, eta)
        assert dM.shape == (6, 6, 6)
        for i in range(6):
            ep, em = eta.copy(), eta.copy()
            ep[i] += h
            em[i] -= h
            fd = (mass_matrix_ned(v, ep) - mass_matrix_ned(v, em)) / (2 * h)
            np.testing.assert_allclose(dM[i], fd, atol=2e-5 * max(1.0, np.abs(fd).max()) + 1e-6)
            np.testing.assert_allclose(dM[i], dM[i].T, atol=1e-9)
        np.testing.assert_array_equal(dM[:3], 0.0)
        assert np.abs(dM[3:]).max() > 10.0  # the angular derivatives are not trivially zero
    # psi-dependence exists because M11 is not isotropic (§1.3)
    e1, e2 = np.zeros(6), np.zeros(6)
    e2[5] = 0.7
    assert np.abs(mass_matrix_ned(v, e1) - mass_matrix_ned(v, e2)).max() > 1.0


def test_S_term_definition(rexrov2):
    """S = sum_{i=4..6} wrap(eta_i) dM_eta/deta_i (wrapped angle errors)."""
    rng = np.random.default_rng(5)
    P = random_P(np.random.default_rng(0))
    for _ in range(5):
        eta = random_state(rng)[0]
        eta[5] += 2 * np.pi * rng.choice([-1, 1])  # unwrapped yaw: S must use the wrapped value
        dM = mass_matrix_ned_derivatives(rexrov2, eta)
        S = sum(wrap_np(eta[i])[0] * dM[i] for i in range(3, 6))
        g = gains_from_action(rexrov2, eta, random_actions(rng, 1)[0], P)
        np.testing.assert_allclose(g.S, S, rtol=1e-10, atol=1e-8)
        np.testing.assert_allclose(g.S, g.S.T, atol=1e-9)


# ---------------------------------------------------------------------------------------------
# V: the P-form and positivity


@pytest.mark.parametrize("gain_kind", ["naive", "action"])
def test_V_equals_P_form(rexrov2, gain_kind):
    rng = np.random.default_rng(6)
    P_mat = random_P(np.random.default_rng(0))
    for _ in range(20):
        eta, nu, integral = random_state(rng)
        if gain_kind == "naive":
            g = naive_gains(rexrov2, eta)
        else:
            g = gains_from_action(rexrov2, eta, random_actions(rng, 1, sd=1.0)[0], P_mat)
            assert np.abs(g.kp - g.kp.T).max() > 1e-3  # non-symmetric gains exercised
        V = float(lyapunov_function(rexrov2, eta, nu, integral, g))
        Vp, _ = P_form_V(rexrov2.M, eta, nu, integral, g)
        assert V == pytest.approx(Vp, rel=1e-9, abs=1e-9)


def test_V_positive_for_naive_gains(rexrov2):
    rng = np.random.default_rng(7)
    n_checked = 0
    for _ in range(100):
        eta, nu, integral = random_state(rng, angle=0.8)
        integral *= rng.uniform(0, 100)  # large integrals too
        g = naive_gains(rexrov2, eta)
        V = float(lyapunov_function(rexrov2, eta, nu, integral, g))
        assert V > 0
        _, P = P_form_V(rexrov2.M, eta, nu, integral, g)
        lmin = np.linalg.eigvalsh(sym(P))[0]
        assert lmin > 0
        n_checked += 1
    assert n_checked == 100


def test_V_batched_equals_single(rexrov2):
    rng = np.random.default_rng(8)
    states = [random_state(rng) for _ in range(6)]
    eta, nu, integral = (np.array([s[i] for s in states]) for i in range(3))
    g = naive_gains(rexrov2, eta)
    Vb = lyapunov_function(rexrov2, eta, nu, integral, g)
    assert Vb.shape == (6,)
    for k in range(6):
        gk = naive_gains(rexrov2, eta[k])
        assert Vb[k] == pytest.approx(
            float(lyapunov_function(rexrov2, eta[k], nu[k], integral[k], gk)), rel=1e-13
        )


# ---------------------------------------------------------------------------------------------
# V_dot: analytic frozen-gain chain rule vs a central difference along the plant's trajectory


def _rk4(plant, eta, nu, integral, tau, current, h):
    def f(e, n):
        ed, nd = state_derivative(plant, e, n, tau, current)
        return ed, nd, -eta_tilde_np(e)  # I_dot = e = -eta_tilde

    k = []
    e, n = eta, nu  # the stages need no integral: I_dot = e depends on the pose only
    for c in (0.0, 0.5, 0.5, 1.0):
        if k:
            de, dn, _ = k[-1]
            e, n = eta + c * h * de, nu + c * h * dn
        k.append(f(e, n))
    w = (1, 2, 2, 1)
    out = []
    for j, x0 in enumerate((eta, nu, integral)):
        out.append(x0 + h / 6 * sum(wi * kk[j] for wi, kk in zip(w, k)))
    return out


@pytest.mark.parametrize(
    "model_name,gain_kind,current",
    [
        ("rexrov2", "naive", (0.0, 0.0, 0.0)),
        ("rexrov2", "naive", (0.3, -0.2, 0.1)),
        ("rexrov2", "action", (0.3, -0.2, 0.1)),
        ("rexrov2-simple", "action", (-0.4, 0.1, 0.05)),
        ("rexrov2-simple", "naive", (0.0, 0.5, 0.0)),
    ],
)
def test_V_dot_matches_finite_difference(rexrov2, model_name, gain_kind, current):
    plant = rexrov2
    model = load_vehicle(model_name)
    rng = np.random.default_rng(9)
    P_mat = random_P(np.random.default_rng(0))
    v_c = np.array(current)
    h = 2e-5
    for _ in range(8):
        eta, nu, integral = random_state(rng)
        if gain_kind == "naive":
            g = naive_gains(model, eta)
        else:
            g = gains_from_action(model, eta, random_actions(rng, 1, sd=1.0)[0], P_mat)
        tau = control_law_np(model, eta, nu, integral, g)
        _, nu_dot = state_derivative(plant, eta, nu, tau, v_c)
        an = float(lyapunov_derivative(model, eta, nu, nu_dot, integral, g))
        xp = _rk4(plant, eta, nu, integral, tau, v_c, h)
        xm = _rk4(plant, eta, nu, integral, tau, v_c, -h)
        Vp = float(lyapunov_function(model, *xp, g))
        Vm = float(lyapunov_function(model, *xm, g))
        V0 = float(lyapunov_function(model, eta, nu, integral, g))
        fd = (Vp - Vm) / (2 * h)
        assert an == pytest.approx(fd, rel=1e-7, abs=1e-10 * abs(V0) + 1e-9)


def test_V_dot_independent_of_z_for_symmetric_gains_and_no_disturbance(rexrov2):
    """§2.3: with symmetric gains, w = 0 (model = plant, no current), the z-terms cancel exactly."""
    rng = np.random.default_rng(10)
    for _ in range(10):
        eta, nu, integral = random_state(rng)
        g = naive_gains(rexrov2, eta)
        vals = []
        for I in (integral, 50.0 * rng.standard_normal(6), np.zeros(6)):
            tau = control_law_np(rexrov2, eta, nu, I, g)
            _, nu_dot = state_derivative(rexrov2, eta, nu, tau)
            vals.append(float(lyapunov_derivative(rexrov2, eta, nu, nu_dot, I, g)))
        np.testing.assert_allclose(vals, vals[0], rtol=1e-7, atol=1e-8)


# ---------------------------------------------------------------------------------------------
# constraint margins vs the paper's check; random_P


def test_rigorous_margins_imply_positive_lambda(rexrov2):
    rng = np.random.default_rng(12)
    P = random_P(np.random.default_rng(0))
    n = 3000
    spread = np.exp(rng.uniform(np.log(1e-3), np.log(1.0), (n, 1)))
    a = rng.normal(1.0, 1.0, (n, 19)) * spread + 1.0 - spread  # some near-isotropic, some wild
    a[: n // 3, :18] = 1.0 + 0.02 * rng.standard_normal((n // 3, 18))
    idx = rng.integers(0, 18, n // 3)
    a[np.arange(n // 3), idx] = -rng.uniform(1e-3, 0.05, n // 3)  # one slightly negative Lambda
    a[:, 18] = np.abs(a[:, 18])
    eta = np.array([random_state(rng)[0] for _ in range(n)])
    g = gains_from_action(rexrov2, eta, a, P)
    c = constraint_margins(g)
    rig = np.all(c[:, :3] > 0, axis=1)
    lam_pos = np.all(a[:, :18] > 0, axis=1)
    assert rig.sum() >= 100 and (~rig).sum() >= 100
    assert (~lam_pos).sum() >= n // 3
    assert np.all(lam_pos[rig])  # rigorous => paper (c1..c3 part)
    # paper does not imply rigorous (P is not orthogonal)
    assert np.any(lam_pos & ~rig)
    # M_i = P diag(Lambda_i) P^-1 and c1..c3 = lmin sym(M_i), checked with numpy
    Pi = np.linalg.inv(P)
    for k in range(0, n, 97):
        for i, Mi in enumerate((g.M1, g.M2, g.M3)):
            ref_M = P @ np.diag(a[k, 6 * i : 6 * i + 6]) @ Pi
            np.testing.assert_allclose(Mi[k], ref_M, atol=1e-10)
            assert c[k, i] == pytest.approx(np.linalg.eigvalsh(sym(ref_M))[0], abs=1e-9)


def test_orthogonal_P_makes_both_checks_agree(rexrov2):
    rng = np.random.default_rng(13)
    Q, _ = np.linalg.qr(rng.standard_normal((6, 6)))
    a = rng.normal(0.5, 0.5, (500, 19))
    g = gains_from_action(rexrov2, np.zeros(6), a, Q)
    c = constraint_margins(g)
    np.testing.assert_array_equal(np.all(c[:, :3] > 0, axis=1), np.all(a[:, :18] > 0, axis=1))


def test_positive_actions_softplus(rexrov2):
    rng = np.random.default_rng(14)
    P = random_P(np.random.default_rng(0))
    a = rng.normal(-1.0, 2.0, 19)
    g1 = gains_from_action(rexrov2, np.zeros(6), a, P, positive_actions=True)
    g2 = gains_from_action(rexrov2, np.zeros(6), np.log1p(np.exp(a)), P)
    np.testing.assert_allclose(g1.kp, g2.kp, rtol=1e-12)
    np.testing.assert_allclose(g1.alpha, g2.alpha, rtol=1e-12)


def test_random_P_properties():
    for seed in range(20):
        P = random_P(np.random.default_rng(seed))
        assert P.shape == (6, 6)
        assert np.all((P >= 0) & (P < 1))
        assert np.linalg.cond(P) <= 1e3
        np.testing.assert_array_equal(P, random_P(np.random.default_rng(seed)))
    assert not np.array_equal(random_P(np.random.default_rng(0)), random_P(np.random.default_rng(1)))
    # the redraw loop: a tight bound forces several draws but is still met
    P = random_P(np.random.default_rng(0), max_cond=30.0)
    assert np.linalg.cond(P) <= 30.0
    # the first draw of default_rng(0) (docs/lyapunov.md §2.3) passes the bound and is P itself
    first = np.random.default_rng(0).uniform(0, 1, (6, 6))
    assert np.linalg.cond(first) <= 1e3
    np.testing.assert_array_equal(random_P(np.random.default_rng(0)), first)


# ---------------------------------------------------------------------------------------------
# The naive PID in closed loop


@pytest.fixture(scope="module")
def naive_runs(rexrov2):
    out = {}
    for k, sc in enumerate(("nominal", "sensor_noise", "actuator_noise_current")):
        ep = sample_episodes(sc, 4, 400, rexrov2.n_thrusters, np.random.default_rng(100 + k))
        out[sc] = rollout(rexrov2, LyapunovPID.naive().kernel(4), ep, log=2)
    return out


@pytest.mark.parametrize("scenario", ["nominal", "sensor_noise", "actuator_noise_current"])
def test_naive_passes_both_parameter_checks_everywhere(naive_runs, scenario):
    r = naive_runs[scenario]
    assert r.paper_ok.shape == (4, 400)
    assert r.paper_ok.all()
    assert r.rigorous_ok.all()
    assert np.all(np.isfinite(r.V)) and np.all(np.isfinite(r.V_dot))
    assert np.all(r.V > 0)


def test_naive_paper_alpha_fails_c4(rexrov2):
    ep = sample_episodes("nominal", 2, 50, rexrov2.n_thrusters, np.random.default_rng(1))
    r = rollout(rexrov2, LyapunovPID.naive("paper").kernel(2), ep, log=2)
    assert r.paper_ok.all()  # Lambda and eps are positive ...
    assert not r.rigorous_ok.any()  # ... but alpha = 1 + eps violates constraint 4
    assert np.all(r.margins[..., 3] < 0)


def test_naive_converges_to_setpoint(rexrov2):
    ep = sample_episodes("nominal", 4, 1200, rexrov2.n_thrusters, np.random.default_rng(21))
    assert np.abs(ep.eta0[:, :3]).max() > 0.5  # genuinely displaced starts
    r = rollout(rexrov2, LyapunovPID.naive().kernel(4), ep, log=2)
    final = r.eta[:, -1]
    assert np.abs(final[:, :3]).max() < 0.05
    assert np.degrees(np.abs(wrap_np(final[:, 3:].ravel()))).max() < 1.0
    # the thrusters saturate at the start (|f| = max_thrust), so the test covers the clipped loop
    f = r.tau_cmd[:, 0] @ rexrov2.allocation_pinv.T
    assert np.abs(f).max() > rexrov2.thrusters[0].max_thrust
    # state stability in nominal, and analytic vs FD_frozen sign agreement
    assert r.state_stable.mean() > 0.95
    agree = np.mean(np.sign(r.V_dot) == np.sign(r.V_dot_fd_frozen))
    assert agree >= 0.95


def test_naive_converges_with_model_mismatch(rexrov2, simple):
    ep = sample_episodes("nominal", 4, 1200, rexrov2.n_thrusters, np.random.default_rng(22))
    r = rollout(rexrov2, LyapunovPID.naive().kernel(4), ep, model=simple, log=2)
    final = r.eta[:, -1]
    assert np.abs(final[:, :3]).max() < 0.05
    assert np.degrees(np.abs(wrap_np(final[:, 3:].ravel()))).max() < 1.0
    assert r.rigorous_ok.all()
    # the controller really used the simple model: its gains differ from the plant-model run
    r2 = rollout(rexrov2, LyapunovPID.naive().kernel(4), ep, log=1)
    assert np.abs(r.tau_cmd[:, 0] - r2.tau_cmd[:, 0]).max() > 1.0


def test_simulate_closed_loop_naive(rexrov2):
    eta0 = np.array([0.8, -0.6, 0.4, 0.08, -0.05, 0.4])
    tr = simulate_closed_loop("rexrov2", eta0, steps=1200, controller="naive", scenario="nominal")
    assert tr.eta.shape == (1201, 6)
    assert np.abs(tr.eta[-1, :3]).max() < 0.05
    assert np.degrees(np.abs(tr.eta[-1, 3:])).max() < 1.0
    assert tr.paper_ok.all()
    assert np.all(tr.margins > 0)


def test_control_law_first_step_matches_numpy(rexrov2):
    rng = np.random.default_rng(23)
    ep = sample_episodes("nominal", 3, 1, rexrov2.n_thrusters, rng)
    nu0 = rng.uniform(-0.3, 0.3, (3, 6))
    ep = dataclasses.replace(ep, nu0=nu0)
    r = rollout(rexrov2, LyapunovPID.naive().kernel(3), ep, log=1)
    for b in range(3):
        eta0 = ep.eta0[b]
        g = naive_gains(rexrov2, eta0)
        e0 = -eta_tilde_np(eta0)
        I0 = DT * e0
        tau = control_law_np(rexrov2, eta0, nu0[b], I0, g)
        np.testing.assert_allclose(r.tau_cmd[b, 0], tau, rtol=1e-10, atol=1e-8)
        assert r.alpha[b, 0] == pytest.approx(float(g.alpha), rel=1e-12)


def test_control_law_angle_wrap(rexrov2):
    """A yaw of psi + 2 pi gives the same command (e uses wrapped angles)."""
    eta0 = np.array([[0.3, 0.2, -0.1, 0.05, 0.02, 0.4], [0.3, 0.2, -0.1, 0.05, 0.02, 0.4 + 2 * math.pi]])
    ep = sample_episodes("nominal", 2, 1, rexrov2.n_thrusters, np.random.default_rng(0), eta0=eta0)
    r = rollout(rexrov2, LyapunovPID.naive().kernel(2), ep, log=1)
    np.testing.assert_allclose(r.tau_cmd[0, 0], r.tau_cmd[1, 0], rtol=1e-9, atol=1e-7)
