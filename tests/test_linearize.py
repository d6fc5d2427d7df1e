"""uuvpid.linearize: the plant's (A, B) at a point (docs/deployment.md §8), against its own
structure at rest, independent finite differences and python-control's linearize."""

import numpy as np
import pytest

import uuvpid
from uuvpid.physics.dynamics import state_derivative
from uuvpid.physics.kinematics import jacobian
from uuvpid.physics.linearize import STATE_NAMES, linearize

V = uuvpid.load_vehicle("rexrov2")
# a moving point in a current, every component of nu_r away from 0 (the smooth case)
ETA = np.array([1.0, -2.0, 3.0, 0.2, -0.3, 1.1])
NU = np.array([0.6, -0.3, 0.25, 0.05, -0.04, 0.08])
CURRENT = np.array([0.3, -0.2, 0.05])


def _f(x, tau, current=CURRENT):
    eta_dot, nu_dot = state_derivative(V, x[:6], x[6:], tau, current=current)
    return np.concatenate([eta_dot, nu_dot])


def _richardson(fun, x0, h):
    """Jacobian by central differences at steps h and h/2, Richardson-extrapolated (O(h^4))."""
    cols = []
    for k in range(x0.size):
        d = np.zeros(x0.size)
        d[k] = 1.0

        def c(s, d=d):
            return (fun(x0 + s * d) - fun(x0 - s * d)) / (2 * s)

        cols.append((4 * c(h / 2) - c(h)) / 3)
    return np.array(cols).T


def test_the_lazy_export():
    assert uuvpid.linearize is linearize
    assert "linearize" in uuvpid.__all__


def test_at_rest_the_blocks_are_the_textbook_ones():
    A, B = linearize(V, np.zeros(6), np.zeros(6))
    assert A.shape == (12, 12) and B.shape == (12, 6)
    np.testing.assert_allclose(A[:6, 6:], np.eye(6), atol=1e-10)  # eta_dot = J(0) nu
    # quadratic damping has zero slope at rest: only the linear damping is left (nu rows)
    np.testing.assert_allclose(A[6:, 6:], -V.M_inv @ V.D_lin, rtol=1e-8, atol=1e-11)
    np.testing.assert_allclose(B[6:], V.M_inv, rtol=1e-9, atol=1e-14)
    np.testing.assert_array_equal(B[:6], 0.0)


def test_against_independent_finite_differences():
    A, B = linearize(V, ETA, NU, current=CURRENT)
    x0 = np.concatenate([ETA, NU])
    A_ref = _richardson(lambda x: _f(x, np.zeros(6)), x0, 1e-3)
    B_ref = _richardson(lambda t: _f(x0, t), np.zeros(6), 10.0)
    np.testing.assert_allclose(A, A_ref, rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(B, B_ref, rtol=1e-9, atol=1e-13)
    np.testing.assert_allclose(A[:6, 6:], jacobian(ETA), atol=1e-9)


def test_thruster_input_is_the_wrench_input_times_the_allocation():
    A_w, B_w = linearize(V, ETA, NU, "wrench", current=CURRENT)
    A_t, B_t = linearize(V, ETA, NU, "thrusters", current=CURRENT)
    assert B_t.shape == (12, V.n_thrusters)
    np.testing.assert_array_equal(A_t, A_w)
    np.testing.assert_allclose(B_t, B_w @ V.allocation, rtol=1e-12, atol=1e-15)
    x0 = np.concatenate([ETA, NU])
    B_ref = _richardson(lambda f: _f(x0, V.allocation @ f), np.zeros(V.n_thrusters), 10.0)
    np.testing.assert_allclose(B_t, B_ref, rtol=1e-9, atol=1e-13)


def test_controllable_at_rest_with_the_wrench():
    A, B = linearize(V, np.zeros(6), np.zeros(6))
    C = np.hstack([np.linalg.matrix_power(A, k) @ B for k in range(12)])
    assert np.linalg.matrix_rank(C) == 12
    ct = pytest.importorskip("control")
    assert np.linalg.matrix_rank(ct.ctrb(A, B)) == 12


def test_bad_arguments():
    with pytest.raises(ValueError, match="input"):
        linearize(V, np.zeros(6), np.zeros(6), input="forces")
    with pytest.raises(ValueError, match="eta"):
        linearize(V, np.zeros(5), np.zeros(6))
    with pytest.raises(ValueError, match="eta"):
        linearize(V, [0, 0, 0, 0, np.pi / 2, 0], np.zeros(6))
    with pytest.raises(ValueError, match="current"):
        linearize(V, np.zeros(6), np.zeros(6), current=[np.nan, 0, 0])


def test_statespace_needs_python_control(monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "control", None)  # as if it were not installed
    with pytest.raises(ImportError, match=r"uuvpid\[control\]"):
        linearize(V, np.zeros(6), np.zeros(6), as_statespace=True)


@pytest.mark.parametrize("point", ["rest", "moving"])
@pytest.mark.parametrize("input", ["wrench", "thrusters"])
def test_against_python_control(point, input):
    ct = pytest.importorskip("control")
    eta, nu, cur = (np.zeros(6), np.zeros(6), np.zeros(3)) if point == "rest" else (ETA, NU, CURRENT)
    alloc = np.eye(6) if input == "wrench" else V.allocation
    m = alloc.shape[1]
    plant = ct.nlsys(
        lambda t, x, u, params: _f(x, alloc @ u, cur), None, states=12, inputs=m, outputs=12, name="plant"
    )
    ref = ct.linearize(plant, np.concatenate([eta, nu]), np.zeros(m))
    sys = linearize(V, eta, nu, input, current=cur, as_statespace=True)
    assert isinstance(sys, ct.StateSpace)
    assert list(sys.state_labels) == list(STATE_NAMES) and sys.ninputs == m
    # python-control differences forwards with a 1e-6 step: its error is ~1e-6 of the entries
    np.testing.assert_allclose(sys.A, ref.A, rtol=1e-4, atol=2e-6)
    np.testing.assert_allclose(sys.B, ref.B, rtol=1e-5, atol=1e-10)
    np.testing.assert_array_equal(sys.C, np.eye(12))
