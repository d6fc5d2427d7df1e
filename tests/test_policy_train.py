"""The LB-PID policy network, its use in the closed loop, CEM training, the CLI and the config.

References: docs/training_and_evaluation.md §1 (network, flat weight order, action map) and §2
(CEM), docs/lyapunov.md §2. The MLP is re-implemented here with plain numpy.
"""

from __future__ import annotations

import csv
import dataclasses
import tomllib
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from scipy.special import expit

import reference_scalar as ref
from uuvpid.cli import main
from uuvpid.config import config_from_dict, load_config, presets
from uuvpid.control.closed_loop import rollout
from uuvpid.control.controllers import LBPolicy
from uuvpid.control.lyapunov import gains_from_action, random_P
from uuvpid.control.policy import DEFAULT_INPUT_SCALE, N_WEIGHTS, flatten, forward, sample_actions, unflatten
from uuvpid.learning.train import LOG_COLUMNS, RunDirError, load_policy, train
from uuvpid.physics.scenarios import sample_episodes
from uuvpid.physics.simulator import CONTROL_DT

SHAPES = [(32, 18), (32,), (32, 32), (32,), (19, 32), (19,), (19, 32), (19,)]
HEADER = "epoch,best_cost,elite_mean_cost,population_mean_cost,validation_cost,wall_s"


def np_mlp(w, x):
    """Plain numpy policy: sigmoid, sigmoid, linear mu, softplus + 1e-6 sigma (§6 flat order)."""
    w = np.asarray(w, dtype=float)
    parts, i = [], 0
    for s in SHAPES:
        n = int(np.prod(s))
        parts.append(w[i : i + n].reshape(s))
        i += n
    assert i == w.size
    W1, b1, W2, b2, Wm, bm, Ws, bs = parts
    h1 = expit(W1 @ x + b1)
    h2 = expit(W2 @ h1 + b2)
    return Wm @ h2 + bm, np.logaddexp(0.0, Ws @ h2 + bs) + 1e-6


def quick(epochs=6, seed=0, **train_kw):
    cfg = load_config("quick")
    return replace(cfg, seed=seed, train=replace(cfg.train, epochs=epochs, **train_kw))


def read_log(path: Path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def without_wall(rows):
    return [{k: v for k, v in r.items() if k != "wall_s"} for r in rows]


# ---------------------------------------------------------------------------------------------
# network


def test_weight_count_and_flat_order():
    assert N_WEIGHTS == 2918 == (18 + 1) * 32 + (32 + 1) * 32 + 2 * (32 + 1) * 19
    w = np.arange(N_WEIGHTS, dtype=float)
    parts = unflatten(w)
    assert [p.shape for p in parts] == SHAPES
    # W1 is row-major 32 x 18 and comes first, then b1, ... b_sigma last
    assert parts[0][1, 0] == 18 and parts[0][0, 17] == 17
    assert parts[1][0] == 32 * 18
    assert parts[2][0, 0] == 32 * 18 + 32
    assert parts[7][-1] == N_WEIGHTS - 1
    np.testing.assert_array_equal(flatten(parts), w)
    rng = np.random.default_rng(0)
    ps = [rng.standard_normal(s) for s in SHAPES]
    np.testing.assert_array_equal(unflatten(flatten(ps))[4], ps[4])
    for a, b in zip(unflatten(flatten(ps)), ps):
        np.testing.assert_array_equal(a, b)
    with pytest.raises(ValueError):
        unflatten(np.zeros(N_WEIGHTS - 1))
    with pytest.raises(ValueError):
        flatten(ps[:-1])


def test_forward_matches_numpy_mlp():
    rng = np.random.default_rng(1)
    for _ in range(10):
        w = rng.standard_normal(N_WEIGHTS)
        x = rng.normal(0, 2, 18)
        mu, sigma = forward(w, x)
        mu_r, sig_r = np_mlp(w, x)
        assert mu.shape == sigma.shape == (19,)
        np.testing.assert_allclose(mu, mu_r, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(sigma, sig_r, rtol=1e-12, atol=1e-15)
        assert np.all(sigma > 0)
    # raw SI inputs (p ~ 1e3) saturate the first layer without overflow
    x = np.concatenate([1e3 * rng.standard_normal(6), rng.standard_normal(12)])
    mu, sigma = forward(w, x)
    np.testing.assert_allclose(mu, np_mlp(w, x)[0], rtol=1e-12, atol=1e-12)
    # sigma floor: a very negative sigma pre-activation gives sigma ~ 1e-6
    p = unflatten(np.zeros(N_WEIGHTS))
    p[7] = np.full(19, -800.0)
    assert np.allclose(forward(flatten(p), np.zeros(18))[1], 1e-6, rtol=1e-9)


def test_forward_batched_equals_rows_and_is_pure():
    rng = np.random.default_rng(2)
    W = rng.standard_normal((5, N_WEIGHTS))
    X = rng.standard_normal((5, 18))
    W0, X0 = W.copy(), X.copy()
    mu, sigma = forward(W, X)
    assert mu.shape == (5, 19)
    for k in range(5):
        m, s = forward(W[k], X[k])
        np.testing.assert_array_equal(mu[k], m)
        np.testing.assert_array_equal(sigma[k], s)
    # one weight vector broadcast over a (2, 3, 18) batch
    Xb = rng.standard_normal((2, 3, 18))
    mb, _ = forward(W[0], Xb)
    assert mb.shape == (2, 3, 19)
    np.testing.assert_array_equal(mb[1, 2], forward(W[0], Xb[1, 2])[0])
    mu2, sigma2 = forward(W, X)
    np.testing.assert_array_equal(mu, mu2)
    np.testing.assert_array_equal(sigma, sigma2)
    np.testing.assert_array_equal(W, W0)
    np.testing.assert_array_equal(X, X0)


def test_sample_actions():
    rng = np.random.default_rng(3)
    w, x, xi = rng.standard_normal(N_WEIGHTS), rng.standard_normal(18), rng.standard_normal(19)
    mu, sigma = np_mlp(w, x)
    np.testing.assert_allclose(sample_actions(w, x, xi), mu + sigma * xi, rtol=1e-12)
    np.testing.assert_allclose(sample_actions(w, x, xi, deterministic=True), mu, rtol=1e-12)
    np.testing.assert_allclose(
        sample_actions(w, x, xi, positive_actions=True), np.log1p(np.exp(mu + sigma * xi)), rtol=1e-12
    )


# ---------------------------------------------------------------------------------------------
# the policy in the closed loop


def _episodes_with_velocity(plant, n, steps, seed):
    rng = np.random.default_rng(seed)
    ep = sample_episodes("nominal", n, steps, plant.n_thrusters, rng)
    return dataclasses.replace(ep, nu0=rng.uniform(-0.3, 0.3, (n, 6)))


def _net_input(plant, eta0, nu0):
    """x = [p, eta, I_0] with p = J^-T M nu and I_0 = dt e_0 (numpy + scalar reference)."""
    Ji = np.array(ref.jacobian_inv(list(eta0)))
    p = Ji.T @ plant.M @ nu0
    e0 = -np.concatenate([eta0[:3], [ref.wrap(a) for a in eta0[3:]]])
    return np.concatenate([p, eta0, CONTROL_DT * e0]), e0


def test_positive_actions_keep_the_paper_check(rexrov2):
    rng = np.random.default_rng(4)
    w = rng.standard_normal(N_WEIGHTS)
    P = random_P(np.random.default_rng(0))
    ep = sample_episodes("nominal", 3, 200, rexrov2.n_thrusters, np.random.default_rng(5))
    r = rollout(rexrov2, LBPolicy(w, P, positive_actions=True).kernel(3), ep, log=2)
    assert np.all(r.action > 0)
    assert r.paper_ok.all()
    # the same weights without the transform do fail the paper's check somewhere
    r_raw = rollout(rexrov2, LBPolicy(w, P).kernel(3), ep, log=2)
    assert not r_raw.paper_ok.all()
    assert np.any(r_raw.action <= 0)


@pytest.mark.parametrize("input_scaling", [False, True])
def test_deterministic_action_equals_mu(rexrov2, input_scaling):
    rng = np.random.default_rng(6)
    w = rng.standard_normal(N_WEIGHTS)
    P = random_P(np.random.default_rng(0))
    ep = _episodes_with_velocity(rexrov2, 3, 1, 7)
    pol = LBPolicy(w, P, deterministic=True, input_scaling=input_scaling)
    r = rollout(rexrov2, pol.kernel(3), ep, log=1)
    for b in range(3):
        x, e0 = _net_input(rexrov2, ep.eta0[b], ep.nu0[b])
        assert np.abs(x[:6]).max() > 10  # p is really non-zero
        xs = x * DEFAULT_INPUT_SCALE if input_scaling else x
        mu, _ = forward(w, xs)
        np.testing.assert_allclose(r.action[b, 0], mu, rtol=1e-11, atol=1e-12)
        np.testing.assert_allclose(mu, np_mlp(w, xs)[0], rtol=1e-11, atol=1e-12)
        # and the wrench: g + J^T [kp e + ki I - kd eta_dot] with the gains of that action
        g = gains_from_action(rexrov2, ep.eta0[b], mu, P)
        J = np.array(ref.jacobian(list(ep.eta0[b])))
        tau = np.array(ref.restoring(rexrov2, list(ep.eta0[b]))) + J.T @ (
            g.kp @ e0 + g.ki @ (CONTROL_DT * e0) - g.kd @ (J @ ep.nu0[b])
        )
        np.testing.assert_allclose(r.tau_cmd[b, 0], tau, rtol=1e-9, atol=1e-7)
        assert r.alpha[b, 0] == pytest.approx(float(g.alpha), rel=1e-12)


def test_stochastic_action_uses_episode_noise(rexrov2):
    rng = np.random.default_rng(8)
    w = rng.standard_normal(N_WEIGHTS)
    P = random_P(np.random.default_rng(0))
    ep = _episodes_with_velocity(rexrov2, 2, 1, 9)
    r = rollout(rexrov2, LBPolicy(w, P).kernel(2), ep, log=1)
    for b in range(2):
        x, _ = _net_input(rexrov2, ep.eta0[b], ep.nu0[b])
        mu, sigma = np_mlp(w, x)
        np.testing.assert_allclose(r.action[b, 0], mu + sigma * ep.action_noise[b, 0], rtol=1e-10, atol=1e-12)
        assert np.abs(r.action[b, 0] - mu).max() > 1e-3


def test_population_members(rexrov2):
    """A (n, 2918) policy with ``member`` runs each vehicle with its own row."""
    rng = np.random.default_rng(10)
    W = rng.standard_normal((3, N_WEIGHTS))
    P = random_P(np.random.default_rng(0))
    ep = sample_episodes("nominal", 3, 20, rexrov2.n_thrusters, np.random.default_rng(11))
    r = rollout(rexrov2, LBPolicy(W, P).kernel(3, np.array([2, 0, 1])), ep, log=0)
    for b, m in enumerate([2, 0, 1]):
        one = dataclasses.replace(
            ep,
            **{
                k: getattr(ep, k)[b : b + 1]
                for k in ("eta0", "nu0", "sensor", "sensor_nu", "actuator", "current", "action_noise")
            },
        )
        rb = rollout(rexrov2, LBPolicy(W[m], P).kernel(1), one, log=0)
        assert r.cost[b] == rb.cost[0]


# ---------------------------------------------------------------------------------------------
# training


def _mean_cost(plant, weights, P, ep):
    return float(rollout(plant, LBPolicy(weights, P).kernel(ep.batch), ep, log=0).cost.mean())


@pytest.mark.parametrize("seed", [0, pytest.param(1, marks=pytest.mark.slow)])
def test_training_beats_random_policies(rexrov2, seed):
    """6 CEM epochs: the kept policy costs clearly less than policies drawn from the initial
    search distribution N(0, I), all judged on the same fresh episodes (not used in training)."""
    res = train(quick(6, seed))
    assert len(res.log) == 6
    assert res.selected in ("mean", "best")
    ep = sample_episodes("nominal", 16, 200, rexrov2.n_thrusters, np.random.default_rng(1000 + seed))
    trained = _mean_cost(rexrov2, res.policy.weights, res.policy.P, ep)
    W = np.random.default_rng(2000 + seed).standard_normal((25, N_WEIGHTS))
    rand = np.array([_mean_cost(rexrov2, w, res.policy.P, ep) for w in W])
    assert np.isfinite(trained)
    assert trained < 0.75 * np.median(rand)
    # the CEM search distribution concentrated: population mean cost fell from epoch 1
    assert res.log[-1]["population_mean_cost"] < 0.5 * res.log[0]["population_mean_cost"]


def test_training_same_seed_same_log(tmp_path):
    a = train(quick(4, 3), out_dir=tmp_path / "a")
    b = train(quick(4, 3), out_dir=tmp_path / "b")
    la, lb = read_log(tmp_path / "a" / "train_log.csv"), read_log(tmp_path / "b" / "train_log.csv")
    assert len(la) == 4
    assert without_wall(la) == without_wall(lb)  # the CSV text, bit for bit
    np.testing.assert_array_equal(a.policy.weights, b.policy.weights)
    c = train(quick(4, 4), out_dir=tmp_path / "c")
    assert without_wall(read_log(tmp_path / "c" / "train_log.csv")) != without_wall(la)
    assert not np.array_equal(c.policy.weights, a.policy.weights)


def test_resume_equals_uninterrupted(tmp_path):
    # guards the bug where a resumed run drew its episodes from a fresh OS-entropy stream
    full = train(quick(6, 5), out_dir=tmp_path / "full")
    part = train(quick(6, 5), out_dir=tmp_path / "part", stop_after=3)
    assert len(part.log) == 3
    assert len(read_log(tmp_path / "part" / "train_log.csv")) == 3
    resumed = train(quick(6, 5), out_dir=tmp_path / "part", resume=True)
    lf = read_log(tmp_path / "full" / "train_log.csv")
    lr = read_log(tmp_path / "part" / "train_log.csv")
    assert len(lr) == 6
    assert without_wall(lf) == without_wall(lr)
    assert without_wall(full.log) == without_wall(resumed.log)
    np.testing.assert_array_equal(full.policy.weights, resumed.policy.weights)
    pf = load_policy(tmp_path / "full")
    pr = load_policy(tmp_path / "part" / "policy.npz")
    np.testing.assert_array_equal(pf.weights, pr.weights)
    np.testing.assert_array_equal(pf.P, pr.P)
    assert full.selected == resumed.selected
    assert full.validation_cost == resumed.validation_cost


def test_resume_is_deterministic(tmp_path):
    """Two resumes of the same checkpoint give the same run (no OS entropy leaks in)."""
    import shutil

    train(quick(5, 8), out_dir=tmp_path / "p1", stop_after=2)
    shutil.copytree(tmp_path / "p1", tmp_path / "p2")
    r1 = train(quick(5, 8), out_dir=tmp_path / "p1", resume=True)
    r2 = train(quick(5, 8), out_dir=tmp_path / "p2", resume=True)
    assert without_wall(r1.log) == without_wall(r2.log)
    np.testing.assert_array_equal(r1.policy.weights, r2.policy.weights)


def test_existing_run_dir_refused_then_overwrite(tmp_path):
    out = tmp_path / "run"
    first = train(quick(2, 6), out_dir=out)
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    with pytest.raises(RunDirError):
        train(quick(2, 6), out_dir=out)
    assert issubclass(RunDirError, ValueError)
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    with pytest.raises(RunDirError):
        train(quick(2, 6), out_dir=tmp_path / "empty-never-trained", resume=True)
    again = train(quick(2, 6), out_dir=out, overwrite=True)
    np.testing.assert_array_equal(first.policy.weights, again.policy.weights)
    assert without_wall(read_log(out / "train_log.csv")) == without_wall(
        [{k: "" if v is None else str(v) for k, v in r.items()} for r in first.log]
    )


def test_policy_file_round_trip(tmp_path):
    res = train(quick(2, 7), variant="lb_constrained", out_dir=tmp_path / "r")
    pol = load_policy(tmp_path / "r")
    assert pol.positive_actions and not pol.input_scaling
    np.testing.assert_array_equal(pol.weights, res.policy.weights)
    np.testing.assert_array_equal(pol.P, random_P(np.random.default_rng(0)))
    assert load_policy(tmp_path / "r", deterministic=True).deterministic
    with pytest.raises(ValueError):
        load_policy(tmp_path / "nothing")


# ---------------------------------------------------------------------------------------------
# CLI


def test_cli_train_writes_run_and_refuses_rerun(tmp_path, capsys, snapshot):
    out = tmp_path / "run"
    assert main(["train", "--config", "quick", "--epochs", "2", "--out", str(out), "--quiet"]) == 0
    assert capsys.readouterr().out == ""  # --quiet
    assert sorted(p.name for p in out.iterdir()) == [
        "checkpoint.npz",
        "config.toml",
        "policy.npz",
        "reference.json",  # the naive PID's validation cost, the training figure's reference
        "train_log.csv",
    ]
    text = (out / "train_log.csv").read_text()
    assert text.splitlines()[0] == HEADER
    assert ",".join(LOG_COLUMNS) == HEADER
    assert len(text.splitlines()) == 3
    cfg = load_config(out / "config.toml")
    assert cfg.train.epochs == 2 and cfg.name == "quick"
    snap = snapshot(out)
    assert main(["train", "--config", "quick", "--epochs", "2", "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and str(out) in err
    assert snapshot(out) == snap


def test_cli_resume(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    assert main(["train", "--config", "quick", "--epochs", "2", "--out", str(a), "--quiet"]) == 0
    first = read_log(a / "train_log.csv")
    assert main(["train", "--config", "quick", "--epochs", "4", "--out", str(a), "--quiet", "--resume"]) == 0
    la = read_log(a / "train_log.csv")
    assert len(la) == 4 and la[:2] == first
    assert main(["train", "--config", "quick", "--epochs", "4", "--out", str(b), "--quiet"]) == 0
    assert without_wall(la) == without_wall(read_log(b / "train_log.csv"))
    np.testing.assert_array_equal(load_policy(a).weights, load_policy(b).weights)


def test_cli_bad_config_key(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text("[train]\nepoch = 3\n")
    out = tmp_path / "never"
    assert main(["train", "--config", str(bad), "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1
    assert "epoch" in lines[0] and "train" in lines[0]
    assert "Traceback" not in err
    assert not out.exists()


def test_cli_unknown_preset(tmp_path, capsys):
    assert main(["train", "--config", "no-such-preset", "--out", str(tmp_path / "x"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "no-such-preset" in err


# ---------------------------------------------------------------------------------------------
# config


@pytest.mark.parametrize(
    "text,key",
    [
        ("bogus = 1\n", "bogus"),
        ("[vehicle]\nbogus = 1\n", "bogus"),
        ("[sim]\nbogus = 1\n", "bogus"),
        ("[policy]\nbogus = 1\n", "bogus"),
        ("[cem]\nbogus = 1\n", "bogus"),
        ("[train]\nbogus = 1\n", "bogus"),
        ("[evaluate]\nbogus = 1\n", "bogus"),
        ("[scenarios.nominal]\nbogus = 1\n", "bogus"),
        ("[scenarios.nominal.current_speed]\nbogus = 1\n", "bogus"),
        ("[scenarios.new_one]\nbogus = 1\n", "bogus"),
        ('preset = "quick"\n[train]\nepoch = 3\n', "epoch"),
    ],
)
def test_config_unknown_keys_rejected(tmp_path, text, key):
    f = tmp_path / "c.toml"
    f.write_text(text)
    with pytest.raises(ValueError, match=key):
        load_config(f)


def test_config_bad_values_rejected(tmp_path):
    for text in (
        "[train]\nepochs = 0\n",
        "[sim]\ndt = -1.0\n",
        '[policy]\nalpha_mode = "nope"\n',
        '[train]\nscenario = "undefined"\n',
        "seed = -1\n",
        "[cem]\npopsize = 1\n",
    ):
        f = tmp_path / "c.toml"
        f.write_text(text)
        with pytest.raises(ValueError):
            load_config(f)


def test_config_preset_inheritance(tmp_path):
    paper = load_config("paper")
    f = tmp_path / "c.toml"
    f.write_text('preset = "paper"\nname = "mine"\n[train]\nepochs = 3\n')
    c = load_config(f)
    assert c.name == "mine" and c.train.epochs == 3
    assert c.train.steps == paper.train.steps == 200
    assert c.cem == paper.cem and c.evaluate == paper.evaluate and c.scenarios == paper.scenarios
    # a chain: file -> quick -> paper, merged table by table (not replaced wholesale)
    f.write_text('preset = "quick"\n[train]\nsteps = 100\n')
    c = load_config(f)
    q = load_config("quick")
    assert c.train.steps == 100 and c.train.epochs == q.train.epochs == 8
    assert c.train.validation_episodes == q.train.validation_episodes
    assert c.name == "quick" and c.cem == paper.cem
    assert q.evaluate.episodes == 3 and q.evaluate.controllers == paper.evaluate.controllers
    # the scenario override keeps the built-in scenario's other fields
    f.write_text(
        'preset = "paper"\n[scenarios.actuator_noise_current]\nactuator_sigma = 10.0\n'
        "[scenarios.actuator_noise_current.current_speed]\nmean = 0.5\n"
    )
    c = load_config(f)
    s, s0 = c.scenario("actuator_noise_current"), paper.scenario("actuator_noise_current")
    assert s.actuator_sigma == 10.0 and s.current_speed.mean == 0.5
    assert s.current_speed.mu == s0.current_speed.mu
    assert s.current_horizontal_angle == s0.current_horizontal_angle


@pytest.mark.parametrize("name", ["paper", "quick", "improved"])
def test_config_to_toml_round_trip(name, tmp_path):
    assert name in presets()
    c = load_config(name)
    assert config_from_dict(tomllib.loads(c.to_toml())) == c
    f = tmp_path / "c.toml"
    f.write_text(c.to_toml())
    assert load_config(f) == c
    assert load_config(f).hash() == c.hash()


def test_config_to_toml_round_trip_custom(tmp_path):
    f = tmp_path / "c.toml"
    f.write_text(
        'preset = "paper"\nseed = 7\n[policy]\ninput_scaling = true\nP_max_cond = 50.0\n'
        "[scenarios.strong_current]\nactuator_sigma = 5.0\n"
        "[scenarios.strong_current.current_speed]\nmean = 0.8\nmu = 0.1\nsigma = 0.05\n"
        "lo = 0.0\nhi = 1.5\n"
        "[scenarios.strong_current.current_horizontal_angle]\ninit_range = [-1.0, 1.0]\n"
        '[evaluate]\nscenarios = ["nominal", "strong_current"]\n'
    )
    c = load_config(f)
    assert c.seed == 7 and c.policy.input_scaling and c.policy.P_max_cond == 50.0
    assert c.scenario("strong_current").current_horizontal_angle.init_range == (-1.0, 1.0)
    c2 = config_from_dict(tomllib.loads(c.to_toml()))
    assert c2 == c
    assert c2 != load_config("paper")
