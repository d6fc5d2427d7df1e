"""The public functions that loop over compiled kernels (docs/architecture.md §2) against slow,
obvious numpy versions of the same equations, and the named gain-workspace slots (§4).

The references below are the numpy implementations these functions had before they were made
to wrap their kernels; they are written to be read and import nothing compiled.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

import uuvpid
from uuvpid import load_vehicle
from uuvpid.control import lyapunov
from uuvpid.control.lyapunov import Gains, constraint_margins, gains_from_action, naive_gains, random_P
from uuvpid.physics import kernels
from uuvpid.physics.dynamics import damping_matrix
from uuvpid.physics.thrusters import allocate, rotor_speed, thrust
from uuvpid.physics.vehicle import vehicle_from_dict

VEHICLES = ("rexrov2", "rexrov2-simple")
SHAPES = ((), (7,), (2, 3))


# ---------------------------------------------------------------------------------------------
# The references (numpy, batched over leading axes)


def ref_allocate(v, tau):
    """clip(B^+ tau, -f_max, f_max) per thruster."""
    f = np.asarray(tau, dtype=float) @ v.allocation_pinv.T
    lim = np.array([th.max_thrust for th in v.thrusters])
    return np.clip(f, -lim, lim)


def ref_rotor_speed(v, f):
    """sign(f) sqrt(|f| / k)."""
    k = np.array([th.rotor_constant for th in v.thrusters])
    return np.sign(f) * np.sqrt(np.abs(f) / k)


def ref_thrust(v, w):
    """k |w| w."""
    k = np.array([th.rotor_constant for th in v.thrusters])
    return k * np.abs(w) * w


def ref_damping(v, nu_r):
    """D_l + diag(D_q |nu_r|)."""
    nu_r = np.asarray(nu_r, dtype=float)
    out = np.broadcast_to(v.D_lin, nu_r.shape[:-1] + (6, 6)).copy()
    idx = np.arange(6)
    out[..., idx, idx] += v.D_quad * np.abs(nu_r)
    return out


def ref_margins(g):
    """lmin sym(M1), sym(M2), sym(M3), sym(1/2 (1 - alpha) kd - alpha M_eta + alpha/2 S), alpha."""

    def sym(A):
        return 0.5 * (A + np.swapaxes(A, -1, -2))

    a = np.asarray(g.alpha, dtype=float)[..., None, None]
    c4 = 0.5 * (1 - a) * g.kd - a * g.M_eta + 0.5 * a * g.S
    cs = [np.linalg.eigvalsh(sym(m))[..., 0] for m in (g.M1, g.M2, g.M3, c4)]
    return np.stack(cs + [np.asarray(g.alpha, dtype=float) * np.ones_like(cs[0])], axis=-1)


# ---------------------------------------------------------------------------------------------
# Thrusters


@pytest.mark.parametrize("name", VEHICLES)
@pytest.mark.parametrize("shape", SHAPES)
def test_thruster_functions_match_the_reference(name, shape):
    v = load_vehicle(name)
    rng = np.random.default_rng(len(shape))
    tau = rng.uniform(-4000.0, 4000.0, shape + (6,))  # enough to saturate some thrusters
    f = allocate(v, tau)
    assert f.shape == shape + (v.n_thrusters,)
    np.testing.assert_allclose(f, ref_allocate(v, tau), rtol=1e-12, atol=1e-9)
    fmax = np.array([th.max_thrust for th in v.thrusters])
    assert np.all(np.abs(f) <= fmax)
    force = rng.uniform(-1600.0, 1600.0, shape + (v.n_thrusters,))
    w = rotor_speed(v, force)
    np.testing.assert_allclose(w, ref_rotor_speed(v, force), rtol=1e-13, atol=0)
    omega = rng.uniform(-300.0, 300.0, shape + (v.n_thrusters,))
    np.testing.assert_allclose(thrust(v, omega), ref_thrust(v, omega), rtol=1e-13, atol=0)


def test_thruster_functions_broadcast_as_numpy_did():
    rexrov2 = load_vehicle("rexrov2")
    n = rexrov2.n_thrusters
    for x in (250.0, [[250.0]], np.full((3, 1), -40.0)):
        shape = np.broadcast_shapes(np.shape(x), (n,))
        assert rotor_speed(rexrov2, x).shape == shape
        np.testing.assert_allclose(
            rotor_speed(rexrov2, x), ref_rotor_speed(rexrov2, np.asarray(x)), rtol=1e-13
        )
        np.testing.assert_allclose(thrust(rexrov2, x), ref_thrust(rexrov2, np.asarray(x)), rtol=1e-13)
    assert rotor_speed(rexrov2, np.zeros(n)).tolist() == [0.0] * n
    # by name, like the other public functions
    np.testing.assert_array_equal(allocate("rexrov2", np.ones(6)), allocate(rexrov2, np.ones(6)))


def test_thruster_functions_name_their_bad_argument():
    v = load_vehicle("rexrov2")
    for fn, arg, bad in (
        (allocate, "tau_cmd", np.ones(5)),
        (allocate, "tau_cmd", [np.nan] * 6),
        (rotor_speed, "force", np.ones(5)),
        (rotor_speed, "force", "abc"),
        (rotor_speed, "force", [np.inf] * 6),
        (thrust, "omega", np.ones((2, 4))),
        (thrust, "omega", [[1.0] * 6, [1.0] * 5]),
    ):
        with pytest.raises(ValueError, match=arg):
            fn(v, bad)


def test_the_loop_kernel_is_the_public_chain():
    """The rotor set-points of the compiled loop are rotor_speed(allocate(tau)), bit for bit."""
    v = load_vehicle("rexrov2")
    rng = np.random.default_rng(3)
    vk = v.kernel()
    for tau in rng.uniform(-4000.0, 4000.0, (20, 6)):
        w_cmd = np.empty(v.n_thrusters)
        kernels.thruster_command(vk, tau, np.zeros(v.n_thrusters), w_cmd)
        np.testing.assert_array_equal(w_cmd, rotor_speed(v, allocate(v, tau)))
        # at the set-point's steady state the thrusters deliver B thrust(w_cmd)
        tau_thr = np.empty(6)
        kernels.thruster_wrench(vk, w_cmd, w_cmd, 0.0, tau_thr)
        np.testing.assert_allclose(tau_thr, v.allocation @ thrust(v, w_cmd), rtol=1e-12, atol=1e-9)


def test_a_vehicle_without_thrusters_gives_empty_results():
    d = load_vehicle("rexrov2").to_dict()
    d.pop("thrusters")
    bare = vehicle_from_dict(d, "bare")
    assert allocate(bare, np.ones((4, 6))).shape == (4, 0)
    assert rotor_speed(bare, np.ones((4, 0))).shape == (4, 0)


# ---------------------------------------------------------------------------------------------
# Damping


@pytest.mark.parametrize("name", VEHICLES)
@pytest.mark.parametrize("shape", SHAPES)
def test_damping_matrix_matches_the_reference(name, shape):
    v = load_vehicle(name)
    nu_r = np.random.default_rng(5).uniform(-2.0, 2.0, shape + (6,))
    D = damping_matrix(v, nu_r)
    assert D.shape == shape + (6, 6)
    np.testing.assert_array_equal(D, ref_damping(v, nu_r))  # the same two operations per entry


def test_damping_matrix_with_full_linear_damping_and_bad_input():
    d = load_vehicle("rexrov2").to_dict()
    Dl = np.diag([74.82, 69.48, 728.4, 268.8, 309.77, 105.0]) + np.random.default_rng(9).uniform(
        -5, 5, (6, 6)
    )
    d["linear_damping"] = Dl.tolist()
    v = vehicle_from_dict(d, "full")
    nu_r = np.random.default_rng(1).uniform(-1.0, 1.0, (5, 6))
    np.testing.assert_array_equal(damping_matrix(v, nu_r), ref_damping(v, nu_r))
    for bad, match in ((np.ones(5), "nu_r"), ([np.nan] * 6, "NaN")):
        with pytest.raises(ValueError, match=match):
            damping_matrix(v, bad)


# ---------------------------------------------------------------------------------------------
# Constraint margins


def _scale(g):
    return max(1.0, float(np.max(np.abs(g.kd))), float(np.max(np.abs(g.M_eta))))


@pytest.mark.parametrize("alpha_mode", ["corrected", "paper"])
def test_constraint_margins_match_the_reference(alpha_mode):
    rng = np.random.default_rng(21)
    P = random_P(np.random.default_rng(0))
    eta = rng.uniform(-1.0, 1.0, (2, 3, 6))
    a = np.abs(rng.normal(1.0, 1.0, (2, 3, 19)))
    a[0, 0, :18] -= 1.5  # some negative Lambda: negative c1..c3
    g = gains_from_action("rexrov2", eta, a, P, alpha_mode=alpha_mode)
    c = constraint_margins(g)
    assert c.shape == (2, 3, 5)
    np.testing.assert_allclose(c, ref_margins(g), rtol=1e-12, atol=1e-12 * _scale(g))
    np.testing.assert_array_equal(c[..., 4], g.alpha)
    g0 = naive_gains("rexrov2-simple", np.zeros(6))
    assert constraint_margins(g0).shape == (5,)
    np.testing.assert_allclose(constraint_margins(g0), ref_margins(g0), rtol=1e-12, atol=1e-12 * _scale(g0))


def test_constraint_margins_broadcast_and_non_finite_gains():
    g = naive_gains("rexrov2", np.zeros((4, 6)))
    # a Gains whose fields have different (broadcastable) lead shapes: one M1 for every pose
    g1 = Gains(**{**{f: getattr(g, f) for f in lyapunov._GAIN_FIELDS}, "alpha": g.alpha, "M1": g.M1[0]})
    np.testing.assert_allclose(constraint_margins(g1), constraint_margins(g), rtol=1e-14)
    bad = Gains(**{**{f: getattr(g, f).copy() for f in lyapunov._GAIN_FIELDS}, "alpha": g.alpha})
    bad.kd[2, 0, 0] = np.nan
    c = constraint_margins(bad)
    assert np.all(np.isnan(c[2, :4])) and c[2, 4] == g.alpha[2]
    np.testing.assert_array_equal(c[[0, 1, 3]], constraint_margins(g)[[0, 1, 3]])


# ---------------------------------------------------------------------------------------------
# The gain workspace: named slots only


def test_workspace_slots_are_named_and_distinct():
    names = [
        "GW_JINV",
        "GW_M_ETA",
        "GW_S",
        "GW_KD",
        "GW_KI",
        "GW_KP",
        "GW_M1",
        "GW_M2",
        "GW_M3",
        "GW_TMP",
        "GW_X",
        "GW_J",
        "GW_VEC",
        "GW_B",
    ]
    slots = [getattr(lyapunov, n) for n in names]
    assert sorted(slots) == list(range(lyapunov.N_GW))
    # the gains block is contiguous and in the order Gains fields are returned in
    assert lyapunov.GW_M3 + 1 - lyapunov.GW_M_ETA == len(lyapunov._GAIN_FIELDS)
    order = [getattr(lyapunov, "GW_" + f.upper()) for f in lyapunov._GAIN_FIELDS]
    assert order == list(range(lyapunov.GW_M_ETA, lyapunov.GW_M3 + 1))


def test_no_numbered_workspace_slot_is_left_in_the_kernels():
    root = Path(uuvpid.__file__).parent / "control"
    for path in sorted(root.glob("*.py")):
        text = path.read_text()
        assert not re.search(r"\bgw\[\d", text), path.name
        assert not re.search(r"\((?:12), 6, 6\)", text), path.name
