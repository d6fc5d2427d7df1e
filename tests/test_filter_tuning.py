"""The pose filter as part of a PID-family controller: config, kernel, joint tuning, files, export.

The filter itself (its equation, the loop hook, the numpy twin) is checked in test_loop_hooks.py;
here: that a controller carries its gain l everywhere it goes (docs/pose_filter.md §4).
"""

import json

import numpy as np
import pytest

from uuvpid import load_vehicle
from uuvpid.artifacts import load_policy, save_policy
from uuvpid.config import load_config
from uuvpid.control.closed_loop import rollout
from uuvpid.control.controllers import ConstantGains, LBPolicy, LyapunovPID, loop_options
from uuvpid.control.pose_filter import filter_step
from uuvpid.interop.export import bundle_from_controller
from uuvpid.interop.runtime import Controller
from uuvpid.learning.train import FILTER_GAIN_MIN, constant_params, filter_gain_of, parameterization, train
from uuvpid.physics.scenarios import sample_episodes
from uuvpid.study.margins import linear_controller

PLANT = load_vehicle("rexrov2")


def _episodes(n=3, steps=60, scenario="sensor_noise", seed=4):
    return sample_episodes(scenario, n, steps, PLANT.n_thrusters, np.random.default_rng(seed))


@pytest.mark.parametrize(
    "override, field",
    [
        ({"policy": {"filter_gain": 0.0}}, "policy.filter_gain"),
        ({"policy": {"filter_gain": 1.5}}, "policy.filter_gain"),
        ({"policy": {"tune_filter": 1}}, "policy.tune_filter"),
    ],
)
def test_bad_filter_options_name_the_field(override, field):
    with pytest.raises(ValueError, match=field.replace(".", r"\.")):
        load_config("paper", override)


def test_the_network_cannot_tune_the_filter():
    cfg = load_config("paper", {"policy": {"tune_filter": True}})  # loads: another variant may use it
    with pytest.raises(ValueError, match=r"policy\.tune_filter needs parameterization"):
        parameterization(cfg.for_variant("lb"))


def test_filter_off_keeps_the_config_hash():
    base = load_config("tuned")
    assert load_config("tuned", {"policy": {"filter_gain": 1.0}}).hash() == base.hash()
    assert load_config("tuned", {"policy": {"filter_gain": 0.05}}).hash() != base.hash()


def test_a_controllers_gain_is_the_loops_filter_bit_for_bit():
    ep = _episodes()
    P = np.eye(6)
    params = np.full(19, 2.0)
    plain = ConstantGains(params, P, certified=True)
    filtered = ConstantGains(params, P, certified=True, filter_gain=0.05)
    a = rollout(PLANT, filtered.kernel(ep.batch), ep, log=1)
    b = rollout(PLANT, loop_options(plain.kernel(ep.batch), filter_gain=0.05), ep, log=1)
    c = rollout(PLANT, plain.kernel(ep.batch), ep, log=1)
    np.testing.assert_array_equal(a.eta, b.eta)
    assert not np.array_equal(a.eta, c.eta)  # the filter changes the loop under sensor noise


def test_population_rows_carry_their_own_gain():
    gains = np.array([1.0, 0.3, 0.02])
    pop = ConstantGains(np.zeros((3, 19)), np.eye(6), filter_gain=gains)
    ck = pop.kernel(6, np.array([0, 0, 1, 1, 2, 2]))
    np.testing.assert_array_equal(ck.filter_gain, np.repeat(gains, 2))
    with pytest.raises(ValueError, match="filter_gain"):
        ConstantGains(np.zeros((3, 19)), np.eye(6), filter_gain=[0.1, 0.2])
    with pytest.raises(ValueError, match="filter_gain"):
        LyapunovPID(filter_gain=-1.0)


def test_the_filter_coordinate_is_the_log_of_the_gain_within_its_bounds():
    z = [0.0, np.log(0.05), 5.0, -50.0]
    np.testing.assert_allclose(filter_gain_of(z), [1.0, 0.05, 1.0, FILTER_GAIN_MIN])
    over = {"policy": {"tune_filter": True, "filter_gain": 0.05}}
    cfg = load_config("tuned", {"variants": {"constant_certified": over}})
    cfg = cfg.for_variant("constant_certified")
    space = parameterization(cfg)
    assert space.dim == 20 and space.x0 is not None
    assert space.x0[-1] == pytest.approx(np.log(0.05))
    X = np.tile(space.x0, (4, 1))
    X[:, -1] = np.log([1.0, 0.5, 0.1, 0.01])
    ctrl = space.build(X, "c")
    np.testing.assert_allclose(ctrl.kernel(4, np.arange(4)).filter_gain, [1.0, 0.5, 0.1, 0.01])
    np.testing.assert_array_equal(ctrl.params, constant_params(X[:, :19], cfg.policy))


def _tiny_filter_config():
    train_opts = {
        "epochs": 3,
        "validation_every": 1,
        "episodes_per_candidate": 2,
        "validation_episodes": 3,
        "steps": 40,
        "scenarios": ["sensor_noise"],
    }
    return load_config(
        "tuned",
        {
            "variants": {
                "constant_certified": {
                    "train": train_opts,
                    "policy": {"tune_filter": True, "filter_gain": 0.1},
                },
                "residual_certified": {"train": {**train_opts, "epochs": 1}},
            }
        },
    )


def test_tuning_the_filter_jointly_round_trips_and_is_deterministic(tmp_path):
    cfg = _tiny_filter_config()
    r1 = train(cfg, "constant_certified", tmp_path / "a")
    r2 = train(cfg, "constant_certified")
    g = float(r1.policy.filter_gain)
    assert FILTER_GAIN_MIN <= g <= 1.0 and g == float(r2.policy.filter_gain)
    np.testing.assert_array_equal(r1.policy.params, r2.policy.params)
    back = load_policy(tmp_path / "a", variant="constant_certified")
    assert back.filter_gain == g
    np.testing.assert_array_equal(back.params, r1.policy.params)
    # a residual corrects the whole base controller, its filter included
    res = train(cfg, "residual_certified", base=r1.policy)
    assert float(res.policy.filter_gain) == g


def test_a_policy_file_without_the_key_loads_unfiltered(tmp_path):
    cfg = load_config("tuned")
    ctrl = ConstantGains(np.zeros(19), np.eye(6), certified=True, name="c", filter_gain=0.2)
    path = save_policy(tmp_path / "p.npz", ctrl, cfg, "constant_certified", "mean", 1.0)
    assert load_policy(path, variant="constant_certified").filter_gain == 0.2
    z = dict(np.load(path))
    del z["filter_gain"]
    np.savez(tmp_path / "old.npz", **z)
    assert load_policy(tmp_path / "old.npz", variant="constant_certified").filter_gain == 1.0
    z["filter_gain"] = np.array(-0.5)
    np.savez(tmp_path / "bad.npz", **z)
    with pytest.raises(ValueError, match="filter_gain"):
        load_policy(tmp_path / "bad.npz", variant="constant_certified")


@pytest.mark.parametrize(
    "ctrl",
    [
        LyapunovPID(filter_gain=0.05, name="naive_filtered"),
        LBPolicy(
            np.random.default_rng(1).standard_normal(2918) * 0.3,
            np.eye(6),
            deterministic=True,
            filter_gain=0.1,
        ),
        ConstantGains(np.full(19, 1.0), np.eye(6), certified=True, filter_gain=0.05),
    ],
    ids=["fixed", "policy", "constant"],
)
def test_the_runtime_filters_as_the_compiled_loop(ctrl):
    """A bundle carries the gain; the numpy runtime replays the loop's filtered commands."""
    steps, n = 120, 2
    ep = _episodes(n, steps)
    rec = rollout(PLANT, ctrl.kernel(n), ep, log=1)
    bundle = json.loads(json.dumps(bundle_from_controller(ctrl, "rexrov2")))
    assert bundle["controller"]["filter_gain"] == float(np.asarray(ctrl.filter_gain))
    runtime = Controller(bundle)
    worst = 0.0
    for b in range(n):
        runtime.reset()
        for k in range(steps):
            _, info = runtime.step(rec.eta[b, k] + ep.sensor[b, k], rec.nu[b, k])
            ref = rec.tau_cmd[b, k]
            worst = max(worst, np.abs(info["tau"] - ref).max() / max(1.0, np.abs(ref).max()))
    assert worst < 1e-9
    unfiltered = bundle_from_controller(LyapunovPID.naive(), "rexrov2")
    assert "filter_gain" not in unfiltered["controller"]  # an older runtime reads it as it is


def test_the_linearised_controller_carries_the_filter():
    """The margins' linear controller of a filtered PID is the filter (numpy, `filter_step`) in
    series with the unfiltered law, checked on a small-signal sequence near rest."""
    dt, gain = 0.05, 0.1
    law = linear_controller(LyapunovPID.naive(), "rexrov2", dt=dt)
    lin = linear_controller(LyapunovPID(filter_gain=gain), "rexrov2", dt=dt)
    assert lin.A.shape == (18, 18) and lin.info["filter_gain"] == gain
    y = np.random.default_rng(3).standard_normal((40, 12)) * 1e-8  # J(eta_hat) - I = O(1e-8)
    s, x = np.zeros(6), np.zeros(18)
    eta_hat, nu_prev = np.zeros(6), np.zeros(6)
    for k in range(40):
        eta_hat = filter_step(eta_hat, nu_prev, y[k, :6], y[k, 6:], gain, dt)
        nu_prev = y[k, 6:]
        ref = law.C @ s + law.D @ np.concatenate([eta_hat, nu_prev])
        s = law.A @ s + law.B @ np.concatenate([eta_hat, nu_prev])
        tau = lin.C @ x + lin.D @ y[k]
        x = lin.A @ x + lin.B @ y[k]
        np.testing.assert_allclose(tau, ref, rtol=1e-6, atol=1e-9 * np.abs(ref).max())
    unfiltered = linear_controller(LyapunovPID(filter_gain=1.0), "rexrov2", dt=dt)
    np.testing.assert_array_equal(unfiltered.D, law.D)
