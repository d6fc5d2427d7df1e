"""Tests for the Cross-Entropy Method optimiser (uuvpid.learning.optim.cem)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from uuvpid.learning.optim import CEM, CEMConfig, CEMResult


def _run(f, dim, config, seed):
    opt = CEM(dim, config, rng=np.random.default_rng(seed))
    while not opt.stop():
        X = opt.ask()
        opt.tell(X, f(X))
    return opt


def _rosenbrock(X):
    return np.sum(100.0 * (X[:, 1:] - X[:, :-1] ** 2) ** 2 + (1.0 - X[:, :-1]) ** 2, axis=1)


# --------------------------------------------------------------------- optimise
def test_minimises_shifted_sphere_20d():
    shift = np.random.default_rng(123).uniform(-2.0, 2.0, size=20)

    def sphere(X):
        return np.sum((X - shift) ** 2, axis=1)

    # noise_var bounds the final precision (samples never get tighter than
    # sqrt(noise_var) per coordinate), so use 1e-3 instead of the default 0.1;
    # init_var=4 so the initial cloud covers the shift in [-2, 2].
    cfg = CEMConfig(popsize=50, noise_var=1e-3, init_var=4.0, max_epochs=150)
    opt = _run(sphere, 20, cfg, seed=0)
    r = opt.result
    assert r.epoch == 150
    assert r.evaluations == 150 * 50
    assert np.max(np.abs(r.best_x - shift)) < 0.15
    assert np.max(np.abs(r.mean - shift)) < 0.15
    assert r.best_cost == pytest.approx(sphere(r.best_x[None, :])[0])
    assert r.best_cost < 0.05
    # Started at 0, so the initial cost was about |shift|^2 ~ 25; make sure we
    # really moved towards the optimum rather than being lucky.
    assert r.best_cost < 1e-2 * float(sphere(np.zeros((1, 20)))[0])


def test_minimises_rosenbrock_10d():
    # The default noise_var=0.1 injects isotropic noise far wider than the
    # narrow curved Rosenbrock valley, so the search can never resolve it; a
    # tiny noise_var (1e-5) lets the elite covariance shape itself along the
    # valley. Too little noise (<= 1e-6) makes CEM collapse prematurely, so
    # elite_frac=0.3 / popsize=100 are used to slow the shrinkage. Note that
    # 10-D Rosenbrock has a local minimum near x0 = -1 (cost ~ 3.99); about
    # 1 seed in 10 ends there, which is a property of the problem, so the
    # seed is fixed.
    cfg = CEMConfig(popsize=100, elite_frac=0.3, noise_var=1e-5, max_epochs=4000, target_cost=1e-2)
    opt = _run(_rosenbrock, 10, cfg, seed=0)
    r = opt.result
    assert "target_cost" in opt.stop(), opt.stop()
    assert r.best_cost <= 1e-2
    assert np.max(np.abs(r.best_x - 1.0)) < 0.2
    assert r.best_cost == pytest.approx(_rosenbrock(r.best_x[None, :])[0])


# ------------------------------------------------------------ sampling law
def _told_optimizer(dim, cfg, seed):
    """Tell one hand-made population with known elites; return opt, mu, Delta."""
    rng = np.random.default_rng(seed)
    opt = CEM(dim, cfg, rng=np.random.default_rng(seed + 1))
    P, k = cfg.popsize, cfg.n_elites
    X = rng.normal(size=(P, dim)) * np.linspace(0.5, 2.0, dim) + 3.0
    costs = rng.permutation(P).astype(float)  # elites = rows with costs 0..k-1
    opt.tell(X, costs)
    elites = X[np.argsort(costs)[:k]]
    mu = elites.mean(axis=0)
    delta = (elites - mu).T  # (D, k)
    return opt, mu, delta


def _cov_tolerance(sigma, n, z=5.0):
    # Standard error of a Gaussian sample-covariance entry:
    # Var(S_ij) ~= (S_ii S_jj + S_ij^2) / n.
    d = np.diag(sigma)
    return z * np.sqrt((np.outer(d, d) + sigma**2) / n)


def test_full_covariance_samples_match_formula():
    D = 5
    cfg = CEMConfig(popsize=20, elite_frac=0.25, noise_var=0.1)  # k = 5
    opt, mu, delta = _told_optimizer(D, cfg, seed=7)
    k = cfg.n_elites
    assert k == 5
    np.testing.assert_allclose(opt.mean, mu)
    np.testing.assert_allclose(opt.elite_deviations, delta)

    W = np.concatenate([opt.ask() for _ in range(5000)])  # 100k samples
    assert W.shape == (100_000, D)
    n = W.shape[0]
    expected = delta @ delta.T / (k - 1) + cfg.noise_var * np.eye(D)
    emp_cov = np.cov(W, rowvar=False)
    emp_mean = W.mean(axis=0)

    np.testing.assert_array_less(np.abs(emp_mean - mu), 5.0 * np.sqrt(np.diag(expected) / n))
    np.testing.assert_array_less(np.abs(emp_cov - expected), _cov_tolerance(expected, n))
    # Sanity: the tolerance is tight enough to tell apart the common mistakes
    # of normalising by k instead of k-1, or dropping the noise term.
    wrong_norm = delta @ delta.T / k + cfg.noise_var * np.eye(D)
    no_noise = delta @ delta.T / (k - 1)
    assert np.any(np.abs(emp_cov - wrong_norm) > _cov_tolerance(expected, n))
    assert np.any(np.abs(emp_cov - no_noise) > _cov_tolerance(expected, n))


def test_diag_covariance_samples_match_formula():
    D = 5
    cfg = CEMConfig(popsize=20, elite_frac=0.25, noise_var=0.1, covariance="diag")
    opt, mu, delta = _told_optimizer(D, cfg, seed=11)
    k = cfg.n_elites

    W = np.concatenate([opt.ask() for _ in range(5000)])
    n = W.shape[0]
    var_d = np.sum(delta**2, axis=1) / (k - 1) + cfg.noise_var
    expected = np.diag(var_d)
    emp_cov = np.cov(W, rowvar=False)

    np.testing.assert_array_less(np.abs(W.mean(axis=0) - mu), 5.0 * np.sqrt(var_d / n))
    # per-coordinate variances and (zero) off-diagonal covariances
    np.testing.assert_array_less(np.abs(emp_cov - expected), _cov_tolerance(expected, n))
    # the full-covariance law would have visibly different entries here
    full = delta @ delta.T / (k - 1) + cfg.noise_var * np.eye(D)
    assert np.any(np.abs(emp_cov - full) > _cov_tolerance(expected, n))


def test_initial_samples_follow_init_mean_and_var():
    cfg = CEMConfig(popsize=1000, init_mean=-2.0, init_var=0.25)
    opt = CEM(4, cfg, rng=np.random.default_rng(3))
    W = np.concatenate([opt.ask() for _ in range(50)])
    n = W.shape[0]
    np.testing.assert_array_less(np.abs(W.mean(axis=0) + 2.0), 5.0 * math.sqrt(0.25 / n))
    expected = 0.25 * np.eye(4)
    np.testing.assert_array_less(np.abs(np.cov(W, rowvar=False) - expected), _cov_tolerance(expected, n))


# ---------------------------------------------------------------- tell
def test_tell_nan_costs_are_worst_and_ties_are_stable():
    cfg = CEMConfig(popsize=6, elite_frac=0.5)  # k = 3
    opt = CEM(2, cfg, rng=np.random.default_rng(0))
    X = np.arange(12, dtype=float).reshape(6, 2)
    costs = np.array([np.nan, 1.0, 1.0, 1.0, 1.0, np.nan])
    opt.tell(X, costs)
    # ties at 1.0: stable sort keeps rows 1, 2, 3 (in order)
    np.testing.assert_allclose(opt.mean, X[1:4].mean(axis=0))
    np.testing.assert_allclose(opt.elite_deviations, (X[1:4] - X[1:4].mean(axis=0)).T)
    np.testing.assert_array_equal(opt.result.best_x, X[1])
    assert opt.result.best_cost == 1.0

    # elites come from THIS iteration only; best-ever is kept separately
    X2 = X + 100.0
    opt.tell(X2, np.array([5.0, 4.0, 3.0, 2.0, 1.0, 0.5]))
    np.testing.assert_allclose(opt.mean, X2[3:6].mean(axis=0))
    np.testing.assert_array_equal(opt.result.best_x, X2[5])
    assert opt.result.best_cost == 0.5
    opt.tell(X, np.array([9.0, 9.0, 9.0, 9.0, 9.0, 9.0]))
    assert opt.result.best_cost == 0.5
    np.testing.assert_array_equal(opt.result.best_x, X2[5])
    assert opt.result.epoch == 3
    assert opt.result.evaluations == 18
    np.testing.assert_array_equal(opt.history["min_cost"], [1.0, 0.5, 9.0])


def test_result_is_frozen_snapshot():
    opt = CEM(3, CEMConfig(popsize=10), rng=np.random.default_rng(0))
    r0 = opt.result
    assert isinstance(r0, CEMResult)
    assert r0.best_x is None and r0.best_cost == math.inf and r0.epoch == 0
    X = opt.ask()
    opt.tell(X, np.sum(X**2, axis=1))
    r = opt.result
    with pytest.raises(AttributeError):
        r.best_cost = 0.0  # type: ignore[misc]
    with pytest.raises(ValueError):
        r.mean[0] = 1.0  # read-only copy
    np.testing.assert_array_equal(r0.mean, np.zeros(3))  # unaffected by tell


# ------------------------------------------------------------ reproducibility
def _trajectory(opt, f, epochs):
    asks = []
    for _ in range(epochs):
        X = opt.ask()
        asks.append(X)
        opt.tell(X, f(X))
    return asks


@pytest.mark.parametrize("covariance", ["full", "diag"])
def test_save_load_roundtrip_is_bit_for_bit(tmp_path, covariance):
    cfg = CEMConfig(popsize=12, noise_var=0.05, covariance=covariance)

    def f(X):
        c = np.sum((X - 0.5) ** 2, axis=1)
        c[::5] = np.nan  # exercise NaN handling across the restore too
        return c

    ref = CEM(6, cfg, rng=np.random.default_rng(42))
    ref_asks = _trajectory(ref, f, 8)

    a = CEM(6, cfg, rng=np.random.default_rng(42))
    _trajectory(a, f, 5)
    path = tmp_path / "cem_ckpt.npz"
    a.save(path)
    b = CEM.load(path, cfg)
    # a later stop criterion may be passed in when resuming
    assert CEM.load(path, None).config == cfg
    b_asks = _trajectory(b, f, 3)

    for x_ref, x_b in zip(ref_asks[5:], b_asks):
        assert np.array_equal(x_ref, x_b)
    assert np.array_equal(ref.mean, b.mean)
    assert np.array_equal(ref.elite_deviations, b.elite_deviations)
    assert np.array_equal(ref.result.best_x, b.result.best_x)
    assert ref.result.best_cost == b.result.best_cost
    assert (ref.result.epoch, ref.result.evaluations) == (b.result.epoch, b.result.evaluations)
    for key in ("min_cost", "elite_mean_cost"):
        assert np.array_equal(ref.history[key], b.history[key])
    # and the generators are still in lock-step
    assert ref.rng.bit_generator.state == b.rng.bit_generator.state


def test_state_dict_roundtrip_before_first_tell_and_in_memory():
    cfg = CEMConfig(popsize=8)
    a = CEM(3, cfg, rng=np.random.default_rng(5))
    b = CEM.from_state_dict(a.state_dict(), cfg)
    assert np.array_equal(a.ask(), b.ask())
    assert b.result.best_x is None and b.elite_deviations is None


def test_state_dict_is_pickle_free(tmp_path):
    opt = CEM(3, CEMConfig(popsize=8), rng=np.random.default_rng(5))
    X = opt.ask()
    opt.tell(X, X.sum(axis=1))
    sd = opt.state_dict()
    for key, val in sd.items():
        assert np.asarray(val).dtype != object, key
    opt.save(tmp_path / "s.npz")
    with np.load(tmp_path / "s.npz", allow_pickle=False) as data:
        assert set(data.files) == set(sd)


def test_load_rejects_incompatible_config(tmp_path):
    cfg = CEMConfig(popsize=10, elite_frac=0.2)  # k = 2
    opt = CEM(3, cfg, rng=np.random.default_rng(0))
    X = opt.ask()
    opt.tell(X, X.sum(axis=1))
    with pytest.raises(ValueError, match="deltas"):
        CEM.from_state_dict(opt.state_dict(), CEMConfig(popsize=10, elite_frac=0.5))


def test_same_seed_same_result_different_seed_differs():
    def sphere(X):
        return np.sum((X - 1.0) ** 2, axis=1)

    cfg = CEMConfig(popsize=10, max_epochs=20)
    r1 = _run(sphere, 4, cfg, seed=99).result
    r2 = _run(sphere, 4, cfg, seed=99).result
    r3 = _run(sphere, 4, cfg, seed=100).result
    assert np.array_equal(r1.best_x, r2.best_x) and r1.best_cost == r2.best_cost
    assert np.array_equal(r1.mean, r2.mean)
    assert not np.array_equal(r1.best_x, r3.best_x)


def test_does_not_use_global_numpy_rng():
    # the legacy global generator is what must stay untouched, so the test reads it on purpose
    np.random.seed(0)  # noqa: NPY002
    before = np.random.get_state()[1].copy()  # noqa: NPY002
    opt = CEM(3, CEMConfig(popsize=10), rng=np.random.default_rng(1))
    X = opt.ask()
    opt.tell(X, X.sum(axis=1))
    opt.ask()
    assert np.array_equal(np.random.get_state()[1], before)  # noqa: NPY002


# ------------------------------------------------------------------- errors
@pytest.mark.parametrize(
    "field, value",
    [
        ("popsize", 1),
        ("popsize", 2.5),
        ("elite_frac", 0.0),
        ("elite_frac", 1.5),
        ("elite_frac", 0.05),  # round(0.05 * 25) = 1 elite < 2
        ("noise_var", -0.1),
        ("noise_var", float("nan")),
        ("init_mean", float("inf")),
        ("init_var", 0.0),
        ("covariance", "sparse"),
        ("max_epochs", 0),
        ("max_epochs", 3.0),
        ("target_cost", float("nan")),
    ],
)
def test_bad_config_raises_naming_field(field, value):
    with pytest.raises(ValueError, match=field):
        CEMConfig(**{field: value})


def test_popsize_error_message():
    with pytest.raises(ValueError, match=r"popsize must be >= 2, got 1"):
        CEMConfig(popsize=1)


def test_from_dict():
    cfg = CEMConfig.from_dict({"popsize": 40, "covariance": "diag"})
    assert cfg == CEMConfig(popsize=40, covariance="diag")
    assert CEMConfig.from_dict(cfg.to_dict()) == cfg
    with pytest.raises(ValueError, match="bogus"):
        CEMConfig.from_dict({"popsize": 40, "bogus": 1})
    with pytest.raises(ValueError, match="popsize"):
        CEMConfig.from_dict({"popsize": 0})


def test_bad_shapes_raise_naming_argument():
    cfg = CEMConfig(popsize=10)  # k = 2
    opt = CEM(3, cfg, rng=np.random.default_rng(0))
    X = opt.ask()
    c = np.zeros(10)
    with pytest.raises(ValueError, match="solutions"):
        opt.tell(X[:, :2], c)
    with pytest.raises(ValueError, match="solutions"):
        opt.tell(X[0], c)
    with pytest.raises(ValueError, match="solutions"):
        opt.tell(X[:1], c[:1])  # fewer rows than elites
    bad = X.copy()
    bad[0, 0] = np.nan
    with pytest.raises(ValueError, match="solutions"):
        opt.tell(bad, c)
    with pytest.raises(ValueError, match="costs"):
        opt.tell(X, c[:9])
    with pytest.raises(ValueError, match="costs"):
        opt.tell(X, c[:, None])
    assert opt.epoch == 0  # failed tells leave the state untouched
    with pytest.raises(ValueError, match="dim"):
        CEM(0, cfg, rng=np.random.default_rng(0))


# ------------------------------------------------------------------ stop
def test_stop_reports_max_epochs():
    cfg = CEMConfig(popsize=10, max_epochs=7)
    opt = CEM(2, cfg, rng=np.random.default_rng(0))
    n = 0
    while not opt.stop():
        assert opt.stop() == {}
        X = opt.ask()
        opt.tell(X, np.sum(X**2, axis=1))
        n += 1
    assert n == 7
    assert opt.stop() == {"max_epochs": 7}


def test_stop_reports_target_cost_and_is_empty_without_criteria():
    opt = CEM(2, CEMConfig(popsize=10, target_cost=0.5), rng=np.random.default_rng(0))
    assert opt.stop() == {}
    X = np.zeros((10, 2))
    opt.tell(X, np.full(10, 0.4))
    assert opt.stop() == {"target_cost": 0.5}
    free = CEM(2, CEMConfig(popsize=10), rng=np.random.default_rng(0))
    for _ in range(3):
        Y = free.ask()
        free.tell(Y, Y.sum(axis=1))
    assert free.stop() == {}
