"""The performance design (docs/architecture.md §6): faster kernels, the same numbers.

- every kernel is compiled with numba's ``error_model="numpy"`` (no Python ZeroDivisionError
  check on each division), which changes no result;
- paper-scale training is what it was before the speed work: the first epochs of the paper preset
  (25 candidates x 200 steps, seed 0) reproduce the costs logged by the original code, written
  here as exact float literals (repr round-trips). Every change is bit-identical but one: alpha's
  largest eigenvalue comes from the compiled eigensolver instead of LAPACK (docs/lyapunov.md
  §10); LAPACK's path is kept here as the reference, and the gains and alpha agree with it to
  1e-12 relative;
- the kernels the closed loop runs are compiled for one signature each in a rollout;
- two bit-identical rewrites keep their former code here as the reference: the network's layers
  on transposed weights (the plain row-major product in Python floats) and the rotor lag's decays
  computed once per episode (the per-stage exponentials);
- the guided slices that balance a rollout's threads cover the batch.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

# train_log.csv of `uuvpid train --variant lb --seed 0` (paper preset) made before any speed change
REFERENCE_EPOCHS = [
    # (best_cost, elite_mean_cost, population_mean_cost)
    (1.4532280939743192, 2.0084439477020744, 71.09977546932622),
    (2.0922096781357493, 2.5086069950536793, 88.2429652486565),
    (2.1156198782021214, 2.2588296556412253, 13.06696916684826),
]


def test_kernels_use_the_numpy_error_model():
    from uuvpid.control.closed_loop import _loop_step, _loop_step_serial, _rollout, _wrench_step
    from uuvpid.control.lyapunov import _alpha, _gains
    from uuvpid.physics.allocation import _bounded_ls
    from uuvpid.physics.simulator import _step_batch_serial, _thruster_period

    for k in (_rollout, _loop_step, _loop_step_serial, _wrench_step, _alpha, _gains, _thruster_period):
        assert k.targetoptions.get("error_model") == "numpy", k.py_func.__name__
    for k in (_bounded_ls, _step_batch_serial):
        assert k.targetoptions.get("error_model") == "numpy", k.py_func.__name__


def test_twins_are_one_body_with_two_names_and_options():
    """A stepper's parallel and serial kernels are compiled from one Python function (the same
    code object) under two names, so numba's cache (named after the function) keeps them apart."""
    from uuvpid.control.closed_loop import _loop_step, _loop_step_serial, _wrench_step, _wrench_step_serial
    from uuvpid.physics.simulator import _open_loop, _open_loop_serial, _step_batch, _step_batch_serial

    for par, ser in (
        (_loop_step, _loop_step_serial),
        (_wrench_step, _wrench_step_serial),
        (_step_batch, _step_batch_serial),
        (_open_loop, _open_loop_serial),
    ):
        assert par.py_func.__code__ is ser.py_func.__code__
        assert par.py_func.__qualname__ != ser.py_func.__qualname__
        assert par.targetoptions.get("parallel") and not ser.targetoptions.get("parallel")


def test_division_by_zero_in_a_kernel_gives_inf_not_an_exception():
    from uuvpid._jit import njit

    @njit(cache=False)
    def div(a, b):
        return a / b

    assert div(1.0, 0.0) == np.inf
    assert np.isnan(div(0.0, 0.0))


def test_paper_training_matches_the_reference():
    """Best and elite costs to 1e-12 relative. The population mean averages in candidates whose
    closed loop is close to unstable, where a rounding difference of 1e-16 in alpha grows over
    200 steps: it is held to 1e-6."""
    from uuvpid.config import load_config
    from uuvpid.learning.train import train

    cfg = load_config("paper")
    res = train(replace(cfg, train=replace(cfg.train, epochs=len(REFERENCE_EPOCHS))))
    got = np.array([(r["best_cost"], r["elite_mean_cost"], r["population_mean_cost"]) for r in res.log])
    ref = np.array(REFERENCE_EPOCHS)
    np.testing.assert_allclose(got[:, :2], ref[:, :2], rtol=1e-12, atol=0)
    np.testing.assert_allclose(got[:, 2], ref[:, 2], rtol=1e-6, atol=0)


def _alpha_lapack(vehicle, eta, action, P):
    """The gain map's alpha (corrected mode) with numpy's LAPACK, step for step as the kernel
    computed it before the compiled eigensolver: Cholesky of A = sym(kd)/2, C = L^-1 B L^-T,
    lmax(C) by eigvalsh."""
    from scipy.linalg import solve_triangular

    from uuvpid.control.lyapunov import gains_from_action

    g = gains_from_action(vehicle, eta, action, P)
    kd, Me, S = g.kd, g.M_eta, g.S
    A = 0.25 * (kd + kd.T)
    B = A + 0.5 * (Me + Me.T) - 0.25 * (S + S.T)
    eps = min(max(action[18], -30.0), 10.0)
    try:
        L = np.linalg.cholesky(A)
    except np.linalg.LinAlgError:  # sym(kd) indefinite: no bound from c4, the kernel takes 1
        return np.exp(-eps), g
    C = solve_triangular(L, solve_triangular(L, B, lower=True).T, lower=True)
    lmax = np.linalg.eigvalsh(0.5 * (C + C.T))[-1]
    return (1.0 / lmax if lmax > 1.0 else 1.0) * np.exp(-eps), g


def test_gains_and_alpha_match_the_lapack_reference(rexrov2):
    """The compiled eigensolver in alpha against LAPACK, over random poses and actions of both
    signs: alpha and every gain matrix to 1e-12 relative."""
    from uuvpid.control.lyapunov import make_P

    rng = np.random.default_rng(12)
    P = make_P()
    worst_alpha = worst_kp = 0.0
    bounded = 0
    for _ in range(400):
        eta = np.concatenate([rng.uniform(-5, 5, 3), rng.uniform(-1.2, 1.2, 3)])
        action = np.abs(rng.normal(0, 1, 19)) * np.exp(rng.normal(0, 2, 19))
        action[18] = rng.normal(0, 0.5)
        ref, g = _alpha_lapack(rexrov2, eta, action, P)
        worst_alpha = max(worst_alpha, abs(float(g.alpha) / ref - 1))
        bounded += ref < np.exp(-min(max(action[18], -30.0), 10.0))
        kp_ref = g.kd + (2.0 / ref) * g.ki + g.M3
        worst_kp = max(worst_kp, np.max(np.abs(g.kp - kp_ref)) / np.max(np.abs(kp_ref)))
    assert bounded > 100  # the eigenvalue decided alpha in many of the draws
    assert worst_alpha < 1e-12
    assert worst_kp < 1e-12


def test_one_specialisation_per_kernel_in_a_rollout(rexrov2):
    from uuvpid.control.closed_loop import _rollout, rollout
    from uuvpid.control.controllers import LBPolicy, LyapunovPID
    from uuvpid.control.lyapunov import make_P
    from uuvpid.control.policy import N_WEIGHTS
    from uuvpid.physics.scenarios import sample_episodes

    rng = np.random.default_rng(0)
    for B, ctrl in (
        (3, LyapunovPID.naive()),
        (2, LBPolicy(weights=rng.standard_normal((2, N_WEIGHTS)), P=make_P())),
    ):
        ep = sample_episodes("nominal", B, 5, rexrov2.n_thrusters, rng)
        for log in (0, 1, 2):
            r = rollout(rexrov2, ctrl.kernel(B), ep, log=log)
            assert np.all(np.isfinite(r.cost))
    # the loop's hooks keep the types: options in the controller kernel, plants in a bank, the
    # allocation method in the model's kernel (docs/architecture.md §9)
    from uuvpid.control.controllers import loop_options
    from uuvpid.physics.scenarios import PlantSchedule
    from uuvpid.physics.vehicle import vehicle_from_dict

    d = rexrov2.to_dict()
    d["allocation"] = {"method": "bounded_ls"}
    model = vehicle_from_dict(d)
    weak = rexrov2.with_efficiency(0.5)
    ep = sample_episodes("nominal", 2, 5, rexrov2, rng).with_plants(
        [PlantSchedule(rexrov2, weak, 2), PlantSchedule(weak)]
    )
    k = loop_options(LyapunovPID.naive().kernel(2), dof_mask=[1, 1, 1, 0, 0, 1], filter_gain=0.5)
    for log in (0, 2):
        assert np.all(np.isfinite(rollout(rexrov2, k, ep, model=model, log=log).cost))
    assert len(_rollout.signatures) == 1, _rollout.signatures


@pytest.mark.parametrize("log", [0, 2])
def test_rollout_is_deterministic_across_thread_counts(rexrov2, log, monkeypatch):
    import numba

    from uuvpid.control.closed_loop import rollout
    from uuvpid.control.controllers import LBPolicy
    from uuvpid.control.lyapunov import make_P
    from uuvpid.control.policy import N_WEIGHTS
    from uuvpid.physics.scenarios import sample_episodes

    rng = np.random.default_rng(3)
    B = 4
    ctrl = LBPolicy(weights=rng.standard_normal((B, N_WEIGHTS)), P=make_P())
    ep = sample_episodes("sensor_noise", B, 20, rexrov2.n_thrusters, rng)
    k = ctrl.kernel(B, np.arange(B))
    # rollout's threads follow the configured count (numba.config, read without starting numba's
    # thread pool): one thread, then two (the calling thread and a pool thread, guided slices)
    monkeypatch.setattr(numba.config, "NUMBA_NUM_THREADS", 1)
    a = rollout(rexrov2, k, ep, log=log)
    monkeypatch.setattr(numba.config, "NUMBA_NUM_THREADS", 2)
    b = rollout(rexrov2, k, ep, log=log)
    assert np.array_equal(a.cost, b.cost)
    if log == 2:
        assert np.array_equal(a.margins, b.margins, equal_nan=True)
        assert np.array_equal(a.lmin_PQ, b.lmin_PQ, equal_nan=True)


def _plain_mlp(w, x):
    """The policy network in plain Python floats, each output summed b_i + W_i0 x_0 + ... in
    order (the rounding the compiled layers must reproduce bit for bit)."""
    import math

    from uuvpid.control.policy import unflatten

    W1, b1, W2, b2, Wm, bm, Ws, bs = (np.asarray(p).tolist() for p in unflatten(w))

    def layer(W, b, v):
        out = []
        for i in range(len(b)):
            s = b[i]
            for j in range(len(v)):
                s += W[i][j] * v[j]
            out.append(s)
        return out

    def sigmoid(z):
        e = math.exp(-abs(z))
        return (1.0 if z >= 0.0 else e) / (1.0 + e)

    h1 = [sigmoid(z) for z in layer(W1, b1, list(x))]
    h2 = [sigmoid(z) for z in layer(W2, b2, h1)]
    mu = layer(Wm, bm, h2)
    sigma = [math.log1p(math.exp(-abs(z))) + max(z, 0.0) + 1e-6 for z in layer(Ws, bs, h2)]
    return np.array(mu), np.array(sigma)


def test_compiled_layers_round_as_the_plain_row_major_product():
    """The compiled network reads transposed weights (`policy.kernel_weights`) so that a layer
    vectorises across outputs; the sums keep their order, so mu and sigma are bit for bit those
    of the plain product."""
    from uuvpid.control.policy import _KERNEL_ORDER, N_WEIGHTS, forward, kernel_weights

    assert np.array_equal(np.sort(_KERNEL_ORDER), np.arange(N_WEIGHTS))  # a permutation
    rng = np.random.default_rng(7)
    w = rng.standard_normal(N_WEIGHTS)
    kw = kernel_weights(w)
    assert kw[0] == w[0] and kw[1] == w[18]  # W1[0, 0], then W1[1, 0]: column 0 first
    population = rng.standard_normal((5, N_WEIGHTS))
    assert np.array_equal(kernel_weights(population), population[:, _KERNEL_ORDER])
    for _ in range(20):
        x = rng.normal(0.0, 3.0, 18)
        mu, sigma = forward(w, x)
        mu_ref, sigma_ref = _plain_mlp(w, x)
        assert np.array_equal(mu, mu_ref)
        assert np.array_equal(sigma, sigma_ref)


def test_precomputed_rotor_decays_give_the_per_stage_exponentials():
    """`_thruster_period` takes exp(-t/T_i) at a period's stage times from `_period_decays`
    (once per episode) instead of computing them at every stage: the reference below is the
    former per-stage code (`_wrench` at t, the lag by exp(-dt/T_i)); states agree bit for bit."""
    import math

    from uuvpid._jit import njit
    from uuvpid.physics.simulator import (
        _new_decays,
        _new_workspace,
        _rk4,
        _thruster_period,
    )
    from uuvpid.physics.thrusters import _command, _wrench
    from uuvpid.physics.vehicle import load_vehicle

    @njit(cache=False)
    def per_stage_period(vk, eta, nu, omega, omega_cmd, v_c, dt, n_sub):
        ws, J, R = _new_workspace()
        h = dt / n_sub
        tau0, tauh, t0 = ws[10], ws[11], ws[16]
        _wrench(vk, omega, omega_cmd, 0.0, t0)
        for s in range(n_sub):
            for i in range(6):
                tau0[i] = t0[i]
            _wrench(vk, omega, omega_cmd, (s + 0.5) * h, tauh)
            _wrench(vk, omega, omega_cmd, (s + 1.0) * h, t0)
            _rk4(vk, eta, nu, tau0, tauh, t0, v_c, h, ws, J, R)
        for i in range(omega.shape[0]):
            omega[i] = omega_cmd[i] + (omega[i] - omega_cmd[i]) * math.exp(-dt / vk.time_constant[i])

    @njit(cache=False)
    def decayed_period(vk, eta, nu, omega, omega_cmd, v_c, dt, n_sub):
        ws, J, R = _new_workspace()
        _thruster_period(
            vk,
            eta,
            nu,
            omega,
            omega_cmd,
            v_c,
            dt,
            n_sub,
            ws,
            J,
            R,
            _new_decays(vk, dt, n_sub),
        )

    rng = np.random.default_rng(11)
    for name in ("rexrov2", "bluerov2-heavy"):
        vk = load_vehicle(name).kernel()
        n = vk.allocation.shape[1]
        for trial in range(30):
            dt, n_sub = (0.05, 2) if trial < 20 else (float(rng.uniform(0.01, 0.2)), int(rng.integers(1, 6)))
            eta = np.concatenate([rng.normal(0, 2, 3), rng.normal(0, 0.3, 3)])
            nu = rng.normal(0, 0.5, 6)
            omega = rng.normal(0, 50, n)
            omega_cmd = np.empty(n)
            _command(vk, rng.normal(0, 300, 6), np.zeros(n), omega_cmd)
            v_c = rng.normal(0, 0.3, 3)
            a = (eta.copy(), nu.copy(), omega.copy())
            b = (eta.copy(), nu.copy(), omega.copy())
            per_stage_period(vk, *a, omega_cmd, v_c, dt, n_sub)
            decayed_period(vk, *b, omega_cmd, v_c, dt, n_sub)
            for x, y in zip(a, b):
                assert np.array_equal(x, y)


def test_rk4_stage_loop_gives_the_textbook_steps_bit_for_bit():
    """`_rk4` evaluates its four stages at one call site (so that the state derivative is inlined
    once into the plant's period): the reference below is the former code, k1 at the state, then
    k2..k4 at the trial states; states agree bit for bit."""
    from uuvpid._jit import njit
    from uuvpid.physics.dynamics import _rhs
    from uuvpid.physics.simulator import _new_workspace, _rk4
    from uuvpid.physics.vehicle import load_vehicle

    @njit(cache=False)
    def textbook(vk, eta, nu, tau0, tauh, tau1, v_c, h):
        ws, J, R = _new_workspace()
        ke, kn, et, nt, wk = ws[0:4], ws[4:8], ws[8], ws[9], ws[12:16]
        _rhs(vk, eta, nu, tau0, v_c, ke[0], kn[0], wk, R)
        for s in range(1, 4):
            c = 0.5 * h if s < 3 else h
            for i in range(6):
                et[i] = eta[i] + c * ke[s - 1, i]
                nt[i] = nu[i] + c * kn[s - 1, i]
            _rhs(vk, et, nt, tauh if s < 3 else tau1, v_c, ke[s], kn[s], wk, R)
        for i in range(6):
            eta[i] += h / 6.0 * (ke[0, i] + 2.0 * ke[1, i] + 2.0 * ke[2, i] + ke[3, i])
            nu[i] += h / 6.0 * (kn[0, i] + 2.0 * kn[1, i] + 2.0 * kn[2, i] + kn[3, i])

    @njit(cache=False)
    def stage_loop(vk, eta, nu, tau0, tauh, tau1, v_c, h):
        ws, J, R = _new_workspace()
        _rk4(vk, eta, nu, tau0, tauh, tau1, v_c, h, ws, J, R)

    rng = np.random.default_rng(12)
    for name in ("rexrov2", "bluerov2-heavy"):
        vk = load_vehicle(name).kernel()
        for _ in range(40):
            eta = np.concatenate([rng.normal(0, 2, 3), rng.normal(0, 0.4, 3)])
            nu = rng.normal(0, 0.5, 6)
            taus = [rng.normal(0, 300, 6) for _ in range(3)]
            v_c, h = rng.normal(0, 0.3, 3), float(rng.uniform(0.005, 0.1))
            a, b = (eta.copy(), nu.copy()), (eta.copy(), nu.copy())
            textbook(vk, *a, *taus, v_c, h)
            stage_loop(vk, *b, *taus, v_c, h)
            assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])


def test_guided_slices_cover_the_batch_and_end_in_single_rows():
    from uuvpid._jit import guided_slices

    for batch in (1, 2, 3, 7, 25, 26, 100, 1000):
        for threads in (1, 2, 3, 8):
            s = guided_slices(batch, threads)
            assert s[0][0] == 0 and s[-1][1] == batch
            assert all(a[1] == b[0] for a, b in zip(s, s[1:]))  # contiguous, in order
            sizes = [hi - lo for lo, hi in s]
            assert min(sizes) >= 1 and sizes == sorted(sizes, reverse=True)
            assert sizes[-1] == 1
    assert [hi - lo for lo, hi in guided_slices(25, 2)] == [7, 5, 4, 3, 2, 1, 1, 1, 1]


def test_run_in_threads_covers_every_row_once_and_propagates_errors(monkeypatch):
    import threading
    import time

    import numba

    from uuvpid import _jit

    monkeypatch.setattr(numba.config, "NUMBA_NUM_THREADS", 2)
    seen, who = [], set()

    def run(lo, hi):
        seen.extend(range(lo, hi))
        who.add(threading.current_thread().name)
        time.sleep(0.005)  # as a kernel would, without the GIL

    _jit.run_in_threads(run, 25, 2)
    assert sorted(seen) == list(range(25))
    assert len(who) == 2  # the calling thread works too

    def fail_at(row):
        def run(lo, hi):
            if lo <= row < hi:
                raise RuntimeError(f"row {row}")

        return run

    for row in (0, 24):  # the first slice (taken first) and the last one
        with pytest.raises(RuntimeError, match=f"row {row}"):
            _jit.run_in_threads(fail_at(row), 25, 2)


@pytest.mark.slow  # compiles the four parallel twins (make test runs one numba thread: serial twins)
def test_parallel_twins_give_the_serial_twins_numbers_bit_for_bit(rexrov2, monkeypatch):
    """Each stepper and the open-loop simulator run their parallel kernel from a batch of
    `STEP_PARALLEL_MIN` (`ROLLOUT_PARALLEL_MIN`) with more than one numba thread configured, the
    serial twin otherwise: the same states and outputs either way."""
    import numba

    from uuvpid._jit import STEP_PARALLEL_MIN
    from uuvpid.control.closed_loop import LoopStepper, WrenchStepper
    from uuvpid.control.controllers import ActionPID
    from uuvpid.control.lyapunov import make_P
    from uuvpid.physics.scenarios import sample_episodes
    from uuvpid.physics.simulator import BatchSimulator, simulate_open_loop

    B, T = STEP_PARALLEL_MIN, 6
    ep = sample_episodes("actuator_noise_current", B, T, rexrov2, np.random.default_rng(21))
    rng = np.random.default_rng(22)
    actions = np.abs(rng.normal(0.5, 0.2, (T, B, 19)))
    wrenches = rng.normal(0.0, 200.0, (T, B, 6))

    def run(threads: int) -> list:
        monkeypatch.setattr(numba.config, "NUMBA_NUM_THREADS", threads)
        out = []
        ls = LoopStepper(rexrov2, ActionPID(make_P("uniform", 0)), B)
        ls.reset(ep)
        out += [ls.step(actions[k], metrics=True) for k in range(T)]
        ws = WrenchStepper(rexrov2, B)
        ws.reset(ep)
        out += [ws.step(wrenches[k]) for k in range(T)]
        sim = BatchSimulator(rexrov2, B)
        sim.reset(episodes=ep)
        out += [sim.step(wrenches[k]) for k in range(T)]
        tr = simulate_open_loop(rexrov2, ep.eta0, ep.nu0, wrenches[0], steps=20)
        return [*out, (tr.eta, tr.nu)]

    serial, parallel = run(1), run(2)
    from uuvpid.control.closed_loop import _loop_step, _wrench_step
    from uuvpid.physics.simulator import _open_loop, _step_batch

    for k in (_loop_step, _wrench_step, _step_batch, _open_loop):  # the parallel ones did run
        assert k.signatures, k.py_func.__qualname__
    for a, b in zip(serial, parallel, strict=True):
        pairs = zip(a.values(), b.values(), strict=True) if isinstance(a, dict) else zip(a, b, strict=True)
        for x, y in pairs:
            assert np.array_equal(x, y, equal_nan=True)
