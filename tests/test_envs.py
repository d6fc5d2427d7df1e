"""The gymnasium environments: API conformance, reward and episode semantics, the native VectorEnv."""

from __future__ import annotations

import functools
import warnings
from dataclasses import replace

import numpy as np
import pytest

gym = pytest.importorskip("gymnasium")

from gymnasium.utils import seeding  # noqa: E402
from gymnasium.utils.env_checker import check_env  # noqa: E402
from gymnasium.vector import AutoresetMode, SyncVectorEnv  # noqa: E402

import uuvpid.interop.envs as E  # noqa: E402
from uuvpid.control.closed_loop import LoopStepper  # noqa: E402
from uuvpid.control.controllers import ActionPID  # noqa: E402
from uuvpid.control.lyapunov import make_P  # noqa: E402
from uuvpid.control.policy import DEFAULT_INPUT_SCALE  # noqa: E402
from uuvpid.physics.kinematics import wrap  # noqa: E402
from uuvpid.physics.scenarios import sample_episodes  # noqa: E402
from uuvpid.physics.simulator import BatchSimulator  # noqa: E402
from uuvpid.physics.vehicle import load_vehicle  # noqa: E402

# check_env's advice on the unbounded observation box: by design (the actions are normalised)
EXPECTED_WARNINGS = (
    "Box observation space minimum value is -infinity",
    "Box observation space maximum value is infinity",
)
RAW = dict(scaled_observations=False, normalized_actions=False)  # the raw SI / raw-gain options


def _true_cost(eta):
    e = np.concatenate([eta[:3], wrap(eta[3:])])
    return float(np.sum(e * e) / 6.0)


@pytest.mark.parametrize(
    "action_mode,scenario",
    [
        ("gains", "nominal"),
        ("wrench", "nominal"),
        # the disturbed scenarios: the same checks (about 2 s each)
        pytest.param("gains", "actuator_noise_current", marks=pytest.mark.slow),
        pytest.param("wrench", "sensor_noise", marks=pytest.mark.slow),
    ],
)
def test_check_env_passes(action_mode, scenario):
    env = gym.make(E.ENV_ID, action_mode=action_mode, scenario=scenario, render_mode="rgb_array")
    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always")
        check_env(env.unwrapped)  # with a spec: also re-makes the env for each render mode
    unexpected = [str(w.message) for w in rec if not any(s in str(w.message) for s in EXPECTED_WARNINGS)]
    assert not unexpected, unexpected
    env.close()


def test_spaces_and_dtypes():
    env = E.SetpointEnv()
    assert env.observation_space.shape == (18,) and env.observation_space.dtype == np.float32
    assert env.action_space.shape == (19,)
    assert np.all(env.action_space.low == -1.0) and np.all(env.action_space.high == 1.0)
    raw = E.SetpointEnv(**RAW)
    assert np.all(raw.action_space.low == -10.0) and np.all(raw.action_space.high == 10.0)
    w = E.SetpointEnv(action_mode="wrench")
    assert w.action_space.shape == (6,)
    assert np.all(w.action_space.low == -1) and np.all(w.action_space.high == 1)
    obs, info = env.reset(seed=0)
    assert obs.dtype == np.float32 and obs.shape == (18,)
    assert set(info) == {"eta", "nu"}
    np.testing.assert_array_equal(info["nu"], 0.0)
    # initial pose of the scenario: |x, y, z| <= 1 m, |phi, theta| <= 0.1, |psi| <= 0.5 rad
    assert np.all(np.abs(info["eta"]) <= [1, 1, 1, 0.1, 0.1, 0.5])
    # nominal scenario: the observation's eta is the true eta
    np.testing.assert_allclose(obs[6:12], info["eta"], rtol=1e-6)


def test_reset_seed_determinism():
    env = E.SetpointEnv(scenario="sensor_noise")
    a = np.full(19, 0.05, np.float32)  # normalised: the parameters 0.5

    def episode(seed=None, n=5):
        obs, info = env.reset(seed=seed)
        out = [obs]
        for _ in range(n):
            out.append(env.step(a)[0])
        return np.array(out), info["eta"]

    o1, e1 = episode(seed=7)
    o1b, e1b = episode()  # the next episode of the same stream
    o2, e2 = episode(seed=7)
    o2b, e2b = episode()
    o3, e3 = episode(seed=8)
    np.testing.assert_array_equal(o1, o2)
    np.testing.assert_array_equal(o1b, o2b)
    np.testing.assert_array_equal(e1, e2)
    assert not np.array_equal(e1, e1b)
    assert not np.array_equal(e1, e3)
    # the episode draw is the scenario sampler on the env's np_random
    _, info = env.reset(seed=3)
    ref = sample_episodes("sensor_noise", 1, 200, env.plant.n_thrusters, seeding.np_random(3)[0])
    np.testing.assert_array_equal(info["eta"], ref.eta0[0])


@pytest.mark.parametrize("action_mode", ["gains", "wrench"])
def test_reward_is_minus_true_squared_error(action_mode):
    env = E.SetpointEnv(scenario="sensor_noise", action_mode=action_mode)
    env.action_space.seed(0)
    obs, info = env.reset(seed=1)
    for _ in range(20):
        a = env.action_space.sample() if action_mode == "wrench" else np.full(19, 0.05, np.float32)
        obs, r, term, trunc, info = env.step(a)
        assert isinstance(r, float) and not term and not trunc
        assert r == pytest.approx(-_true_cost(info["eta"]), rel=1e-12, abs=1e-300)
        assert set(info) >= {"eta", "nu", "tau_cmd"}
        assert ("alpha" in info) == (action_mode == "gains")
    # the observation is the measured pose (noisy), the reward the true one
    assert np.max(np.abs(obs[6:12] - info["eta"])) > 1e-3


def test_truncation_at_episode_steps():
    env = E.SetpointEnv(episode_steps=5, action_mode="wrench")
    env.reset(seed=0)
    flags = [env.step(np.zeros(6, np.float32))[2:4] for _ in range(5)]
    assert flags == [(False, False)] * 4 + [(False, True)]
    assert env.step_count == 5
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(6, np.float32))
    env.reset()
    assert env.step_count == 0 and env.step(np.zeros(6, np.float32))[3] is False


@pytest.mark.parametrize("action_mode", ["gains", "wrench"])
def test_terminated_only_on_nonfinite_state(action_mode):
    env = E.SetpointEnv(action_mode=action_mode)
    env.action_space.seed(0)
    env.reset(seed=0)
    env._loop.nu[0] = 1e150  # a velocity the RK4 step overflows on
    obs, r, term, trunc, info = env.step(env.action_space.sample())
    assert term and not trunc and r == E.NONFINITE_REWARD
    assert not np.all(np.isfinite(info["eta"]))
    assert obs in env.observation_space and np.all(obs == 0)
    with pytest.raises(RuntimeError, match="not finite"):
        env.step(env.action_space.sample())
    obs, _ = env.reset()
    assert np.all(np.isfinite(obs))


def test_gains_mode_equals_loop_stepper():
    """The env's gains mode is the library's LoopStepper with ActionPID on the same episode."""
    env = E.SetpointEnv(scenario="actuator_noise_current", episode_steps=30, **RAW)
    obs, _ = env.reset(seed=5)
    ep = sample_episodes("actuator_noise_current", 1, 30, env.plant.n_thrusters, seeding.np_random(5)[0])
    ls = LoopStepper(env.plant, ActionPID(env.P), 1)
    x = ls.reset(ep)
    np.testing.assert_array_equal(obs, x[0].astype(np.float32))
    rng = np.random.default_rng(0)
    for _ in range(30):
        a = rng.uniform(0.1, 2.0, 19).astype(np.float32)
        obs, r, *_rest, info = env.step(a)
        out = ls.step(a[None].astype(float))
        np.testing.assert_array_equal(info["eta"], ls.eta[0])
        np.testing.assert_array_equal(info["tau_cmd"], out["tau_cmd"][0])
        assert info["alpha"] == out["alpha"][0]
        np.testing.assert_array_equal(obs, ls.observe()[0].astype(np.float32))


def test_wrench_mode_equals_batch_simulator():
    """Wrench mode: the same thrusters + RK4 step as BatchSimulator, the wrench scaled per axis."""
    env = E.SetpointEnv(scenario="actuator_noise_current", episode_steps=30, action_mode="wrench")
    _, info = env.reset(seed=2)
    ep = sample_episodes("actuator_noise_current", 1, 30, env.plant.n_thrusters, seeding.np_random(2)[0])
    sim = BatchSimulator(env.plant, 1)
    sim.reset(episodes=ep)
    rng = np.random.default_rng(1)
    for _ in range(30):
        a = rng.uniform(-0.3, 0.3, 6).astype(np.float32)
        _, _, _, _, info = env.step(a)
        sim.step((a * env.wrench_scale)[None])
        np.testing.assert_array_equal(info["eta"], sim.eta[0])
        np.testing.assert_array_equal(info["tau_cmd"], a * env.wrench_scale)


def test_wrench_limits_saturate_exactly_one_axis_at_a_time():
    env = E.SetpointEnv(action_mode="wrench")
    lim = E.wrench_limits("rexrov2")
    np.testing.assert_array_equal(env.wrench_scale, lim)
    fmax = np.array([t.max_thrust for t in env.plant.thrusters])
    for j in range(6):
        f = env.plant.allocation_pinv @ (lim[j] * np.eye(6)[j])
        assert np.max(np.abs(f) / fmax) == pytest.approx(1.0)
    assert np.all((lim > 1000) & (lim < 5000))


def test_default_spaces_are_the_raw_ones_scaled():
    """Default: observation * DEFAULT_INPUT_SCALE, parameters = the log map of the action
    (`gain_parameters`, the default action map), else the same."""
    from uuvpid.interop.action_maps import gain_parameters

    raw = E.SetpointEnv(scenario="sensor_noise", episode_steps=12, **RAW)
    env = E.SetpointEnv(scenario="sensor_noise", episode_steps=12)
    o_raw, _ = raw.reset(seed=6)
    o, _ = env.reset(seed=6)
    scale = DEFAULT_INPUT_SCALE.astype(np.float32)
    np.testing.assert_allclose(o, o_raw * scale, rtol=1e-6)  # float32 of the same float64 product
    rng = np.random.default_rng(0)
    for _ in range(12):
        a = rng.uniform(0.01, 0.2, 19).astype(np.float32)
        o_raw, r_raw, *_, i_raw = raw.step(gain_parameters(a, "log"))
        o, r, *_, i = env.step(a)
        assert r == r_raw
        np.testing.assert_array_equal(i["eta"], i_raw["eta"])
        np.testing.assert_allclose(o, o_raw * scale, rtol=1e-6)
    big, clip = E.SetpointEnv(episode_steps=3), E.SetpointEnv(episode_steps=3)
    big.reset(seed=0)
    clip.reset(seed=0)
    np.testing.assert_array_equal(big.step(np.full(19, 5.0))[4]["eta"], clip.step(np.full(19, 1.0))[4]["eta"])


def test_log_action_map_is_a_bounded_map_around_a_reference_pid():
    """action_map="log": u = 0 is Lambda = 3, eps = 2; Lambdas by factors, eps in [-1, 5]; the env
    steps exactly as the raw env given `gain_parameters` of the clipped action."""
    from uuvpid.interop.envs.setpoint import gain_parameters

    zero = gain_parameters(np.zeros(19), "log")
    np.testing.assert_allclose(zero, [3.0] * 18 + [2.0])
    lo, hi = gain_parameters(-np.ones(19), "log"), gain_parameters(np.ones(19), "log")
    np.testing.assert_allclose(lo, [0.3] * 18 + [-1.0])
    np.testing.assert_allclose(hi, [30.0] * 18 + [5.0])
    np.testing.assert_array_equal(gain_parameters(np.full((2, 19), 7.0), "log"), np.stack([hi, hi]))
    u = np.random.default_rng(1).uniform(-1, 1, (50, 19))
    lam = gain_parameters(u, "log")[:, :18].reshape(50, 3, 6)
    assert np.all(lam > 0)  # raw parameters, positive by construction
    level = np.exp(np.log(lam).mean(-1, keepdims=True))  # the group's level, from the group's mean
    np.testing.assert_allclose(
        level[..., 0], 3.0 * np.exp(np.log(10.0) * u[:, :18].reshape(50, 3, 6).mean(-1))
    )
    span = 2 * E.setpoint.LOG_DEVIATION_SPAN  # the six within this log-factor of it (0: equal)
    assert np.all(np.abs(np.log(lam / level)) <= span + 1e-12)
    np.testing.assert_array_equal(gain_parameters(u, "linear", 10.0), u * 10.0)  # the old map
    with pytest.raises(ValueError, match="action_map"):
        gain_parameters(u, "cubic")
    raw = E.SetpointEnv(episode_steps=5, normalized_actions=False, action_bound=np.inf)
    env = E.SetpointEnv(episode_steps=5, action_map="log")
    raw.reset(seed=3)
    env.reset(seed=3)
    for k in range(5):
        a = np.random.default_rng(k).uniform(-1.5, 1.5, 19).astype(np.float32)
        *_, i_raw = raw.step(gain_parameters(a, "log"))
        *_, i = env.step(a)
        np.testing.assert_array_equal(i["eta"], i_raw["eta"])
    for kw in ({"positive_actions": True}, {"normalized_actions": False}, {"action_mode": "wrench"}):
        with pytest.raises(ValueError, match="action_map"):
            E.SetpointEnv(action_map="log", **kw)


def test_scaled_observations_and_positive_actions():
    raw = E.SetpointEnv(**RAW)
    sc = E.SetpointEnv(scaled_observations=True, normalized_actions=False)
    pos = E.SetpointEnv(**RAW, positive_actions=True)
    o_raw, _ = raw.reset(seed=4)
    o_sc, _ = sc.reset(seed=4)
    pos.reset(seed=4)
    np.testing.assert_allclose(o_sc, o_raw * DEFAULT_INPUT_SCALE.astype(np.float32), rtol=1e-6)
    a = np.linspace(-3, 3, 19).astype(np.float32)
    for _ in range(10):
        o_raw, *_, i_raw = raw.step(np.logaddexp(0.0, a.astype(float)))  # softplus given directly
        o_pos, *_, i_pos = pos.step(a)
        np.testing.assert_allclose(i_pos["eta"], i_raw["eta"], rtol=1e-9, atol=1e-12)
    # actions outside the box are clipped to it
    big = E.SetpointEnv(episode_steps=3, **RAW)
    clip = E.SetpointEnv(episode_steps=3, **RAW)
    big.reset(seed=0)
    clip.reset(seed=0)
    np.testing.assert_array_equal(
        big.step(np.full(19, 50.0))[4]["eta"], clip.step(np.full(19, 10.0))[4]["eta"]
    )


def test_render_rgb_array(tmp_path):
    env = E.SetpointEnv(render_mode="rgb_array", scenario="sensor_noise")
    env.reset(seed=0)
    for _ in range(10):
        env.step(np.full(19, 0.5, np.float32))
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
    assert frame.shape[:2] == (320, 640)
    assert frame.std() > 10  # not a blank image
    env.step(np.full(19, 0.5, np.float32))
    assert not np.array_equal(env.render(), frame)
    env.close()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert E.SetpointEnv().render() is None


def _assert_infos_equal(a, b):
    """Same keys, dtypes, shapes and values (NaN == NaN: the diverged sub-env's eta)."""
    assert set(a) == set(b)
    for k in a:
        assert a[k].dtype == b[k].dtype and a[k].shape == b[k].shape, k
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)


def _sync(n, **kw):
    return SyncVectorEnv(
        [functools.partial(E.SetpointEnv, **kw) for _ in range(n)],
        autoreset_mode=AutoresetMode.NEXT_STEP,
    )


@pytest.mark.parametrize(
    "action_mode,scenario", [("gains", "sensor_noise"), ("wrench", "actuator_noise_current")]
)
def test_vector_env_equals_scalar_envs(action_mode, scenario):
    """N copies on the batched loop == N scalar envs (SyncVectorEnv, seeds s + i), step for step,
    over several episodes (autoreset), with one sub-env diverging mid-episode (rows desynchronise)."""
    n, T, kw = 3, 7, dict(action_mode=action_mode, scenario=scenario, episode_steps=7)
    venv = E.SetpointVectorEnv(num_envs=n, **kw)
    senv = _sync(n, **kw)
    assert venv.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    assert venv.single_action_space == senv.single_action_space
    assert venv.single_observation_space == senv.single_observation_space
    o_v, i_v = venv.reset(seed=11)
    o_s, i_s = senv.reset(seed=11)
    np.testing.assert_array_equal(o_v, o_s)
    _assert_infos_equal(i_v, i_s)
    venv.action_space.seed(3)
    n_resets = 0
    for t in range(3 * T + 4):
        if t == 9:  # sub-env 1 diverges on this step: terminated, then autoreset out of phase
            venv._loop.nu[1] = 1e150
            senv.envs[1].unwrapped._loop.nu[0] = 1e150
        a = venv.action_space.sample()
        if action_mode == "gains":
            a = np.abs(a) / 5 + 0.05
        out_v, out_s = venv.step(a), senv.step(a)
        for x, y in zip(out_v[:4], out_s[:4]):
            np.testing.assert_array_equal(x, y)
            assert x.dtype == y.dtype and x.shape == y.shape
        _assert_infos_equal(out_v[4], out_s[4])
        n_resets += n - int(np.sum(out_v[4].get("_tau_cmd", np.zeros(n, bool))))
        if t == 9:
            assert out_v[2].tolist() == [False, True, False]
    assert n_resets >= 3 * n  # every sub-env went through the autoreset path
    np.testing.assert_array_equal(venv.step_count, [e.unwrapped.step_count for e in senv.envs])
    assert len(set(venv.step_count.tolist())) > 1  # rows out of phase after the termination
    # partial reset and a list of seeds, as SyncVectorEnv
    mask = np.array([True, False, True])
    o_v, i_v = venv.reset(seed=[1, 2, 3], options={"reset_mask": mask})
    o_s, i_s = senv.reset(seed=[1, 2, 3], options={"reset_mask": mask.copy()})
    np.testing.assert_array_equal(o_v, o_s)
    _assert_infos_equal(i_v, i_s)


def test_vector_env_next_step_autoreset_semantics():
    venv = E.SetpointVectorEnv(num_envs=2, episode_steps=3, action_mode="wrench")
    obs0, _ = venv.reset(seed=0)
    a = np.zeros((2, 6), np.float32)
    for _ in range(2):
        assert not venv.step(a)[3].any()
    obs, rew, term, trunc, info = venv.step(a)
    assert trunc.all() and not term.any() and np.all(rew < 0)
    obs, rew, term, trunc, info = venv.step(a)  # the reset step: action ignored
    assert np.all(rew == 0) and not term.any() and not trunc.any()
    assert "tau_cmd" not in info and info["_eta"].all()
    assert np.all(venv.step_count == 0)
    assert not np.array_equal(obs, obs0)  # the next episodes of each stream
    frames = E.SetpointVectorEnv(num_envs=2, render_mode="rgb_array")
    frames.reset(seed=0)
    f = frames.render()
    assert isinstance(f, tuple) and len(f) == 2 and f[0].shape == (320, 640, 3)


def test_make_and_make_vec():
    env = gym.make(E.ENV_ID, episode_steps=4, scenario="sensor_noise")
    obs, _ = env.reset(seed=0)
    assert obs.shape == (18,) and isinstance(env.unwrapped, E.SetpointEnv)
    assert env.unwrapped.episode_steps == 4
    for mode in ("vector_entry_point", gym.VectorizeMode.VECTOR_ENTRY_POINT, None):
        venv = gym.make_vec(E.ENV_ID, num_envs=3, vectorization_mode=mode, action_mode="wrench")
        assert isinstance(venv.unwrapped, E.SetpointVectorEnv)
        obs, info = venv.reset(seed=0)
        assert obs.shape == (3, 18) and venv.action_space.shape == (3, 6)
        obs, rew, term, trunc, info = venv.step(venv.action_space.sample())
        assert rew.shape == (3,) and term.dtype == np.bool_ and info["eta"].shape == (3, 6)
        venv.close()
    sync = gym.make_vec(E.ENV_ID, num_envs=2, vectorization_mode="sync")
    assert isinstance(sync.unwrapped, SyncVectorEnv)
    # the spec's time limit (RL code reads it), = the default episode length
    assert gym.spec(E.ENV_ID).max_episode_steps == E.MAX_EPISODE_STEPS == 200
    assert E.SetpointEnv().episode_steps == E.MAX_EPISODE_STEPS
    limited = gym.make_vec(E.ENV_ID, num_envs=2, max_episode_steps=3, action_mode="wrench")
    limited.reset(seed=0)
    trunc = [limited.step(np.zeros((2, 6), np.float32))[3].tolist() for _ in range(3)]
    assert trunc == [[False, False], [False, False], [True, True]]  # as TimeLimit(3) on scalar envs
    # the id of the first releases is an alias of the same environment
    assert E.LEGACY_ENV_ID == "uuvpid/RexROV2Setpoint-v0" and E.ENV_ID == "uuvpid/Setpoint-v0"
    old = gym.make(E.LEGACY_ENV_ID, episode_steps=4, vehicle="bluerov2-heavy")
    assert isinstance(old.unwrapped, E.SetpointEnv) and old.unwrapped.plant.name == "bluerov2-heavy"
    assert E.RexROV2SetpointEnv is E.SetpointEnv and E.RexROV2SetpointVectorEnv is E.SetpointVectorEnv
    # registering again is a no-op (no "overriding" warning)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        E.register_envs()


@pytest.mark.parametrize(
    "kw,name",
    [
        ({"scenario": "calm_sea"}, "scenario"),
        ({"action_mode": "torque"}, "action_mode"),
        ({"episode_steps": 0}, "episode_steps"),
        ({"alpha_mode": "fast"}, "alpha_mode"),
        ({"render_mode": "human"}, "render_mode"),
        ({"action_bound": -1.0}, "action_bound"),
        ({"action_bound": np.inf}, "action_bound"),  # normalised actions need a finite range
        ({"normalized_actions": 1}, "normalized_actions"),
        ({"action_map": "cubic"}, "action_map"),
        ({"vehicle": "no-such-vehicle"}, "vehicle"),
        ({"model": "no-such-vehicle"}, "vehicle"),
    ],
)
def test_bad_kwargs_raise_value_error(kw, name):
    with pytest.raises(ValueError, match=name):
        E.SetpointEnv(**kw)
    with pytest.raises(ValueError, match=name):
        E.SetpointVectorEnv(num_envs=2, **kw)


def test_bad_actions_and_num_envs():
    env = E.SetpointEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action"):
        env.step(np.zeros(6))
    with pytest.raises(ValueError, match="NaN"):
        env.step(np.full(19, np.nan))
    with pytest.raises(ValueError, match="num_envs"):
        E.SetpointVectorEnv(num_envs=0)
    with pytest.raises(ValueError, match="eta0"):
        env.reset(options={"eta0": [1.0, 2.0]})
    obs, info = env.reset(options={"eta0": [0.5, 0, 0, 0, 0, 0.2]})
    np.testing.assert_array_equal(info["eta"], [0.5, 0, 0, 0, 0, 0.2])


# ============================================================================ stepper state API
# The environment moves rows in and out of the library's steppers through get_state / set_state
# only; a state taken and put back must replay the same steps bit for bit.


def test_loop_stepper_state_round_trip():
    B, T = 3, 8
    plant = load_vehicle("rexrov2")
    ep = sample_episodes("actuator_noise_current", B, T, plant.n_thrusters, np.random.default_rng(7))
    ls = LoopStepper(plant, ActionPID(make_P("uniform", 0)), B)
    with pytest.raises(RuntimeError, match="reset"):
        ls.get_state()
    ls.reset(ep)
    a = np.random.default_rng(0).uniform(0.1, 2.0, (T, B, 19))
    for k in range(3):
        ls.step(a[k])
    saved = ls.get_state()
    assert saved.k == 3 and saved.diverged_step.tolist() == [-1] * B
    first = [ls.step(a[k], metrics=True) for k in range(3, 6)]
    end = ls.get_state()
    probe = ls.get_state()
    probe.eta[:] = 1e6  # a copy: changing it changes nothing in the stepper
    assert not np.any(ls.eta == 1e6)
    ls.set_state(saved)
    again = [ls.step(a[k], metrics=True) for k in range(3, 6)]
    other = LoopStepper(plant, ActionPID(make_P("uniform", 0)), B)
    other.set_state(saved, ep)  # a fresh stepper, put on the same episodes
    fresh = [other.step(a[k], metrics=True) for k in range(3, 6)]
    for o1, o2, o3 in zip(first, again, fresh):
        assert set(o1) == set(o2) == set(o3)
        for key in o1:
            np.testing.assert_array_equal(o2[key], o1[key])
            np.testing.assert_array_equal(o3[key], o1[key])
    for st in (ls.get_state(), other.get_state()):
        for f in ("eta", "nu", "omega", "integral", "diverged_step"):
            np.testing.assert_array_equal(getattr(st, f), getattr(end, f))
        assert st.k == end.k == 6
    for bad, match in (
        (replace(saved, eta=np.zeros((B, 5))), "state.eta"),
        (replace(saved, omega=np.zeros((2, plant.n_thrusters))), "state.omega"),
        (replace(saved, k=T + 1), "state.k"),
        (replace(saved, k=1.5), "state.k"),
    ):
        with pytest.raises(ValueError, match=match):
            ls.set_state(bad)
    with pytest.raises(RuntimeError, match="reset"):
        LoopStepper(plant, ActionPID(make_P("uniform", 0)), B).set_state(saved)


def test_batch_simulator_state_round_trip():
    sim = BatchSimulator("rexrov2", 2, "actuator_noise_current")
    with pytest.raises(RuntimeError, match="reset"):
        sim.get_state()
    sim.reset(3, steps=6)
    tau = np.random.default_rng(2).uniform(-500.0, 500.0, (6, 2, 6))
    for k in range(2):
        sim.step(tau[k])
    saved = sim.get_state()
    first = [sim.step(tau[k]) for k in (2, 3)]
    end = sim.get_state()
    sim.set_state(saved)
    assert sim.k == 2 and sim.t == 2 * sim.dt
    again = [sim.step(tau[k]) for k in (2, 3)]
    for m1, m2 in zip(first, again):
        np.testing.assert_array_equal(m2, m1)
    for f in ("eta", "nu", "omega"):
        np.testing.assert_array_equal(getattr(sim.get_state(), f), getattr(end, f))
    for bad, match in (
        (replace(saved, omega=np.zeros((2, 5))), "state.omega"),
        (replace(saved, nu=np.zeros(6)), "state.nu"),
        (replace(saved, k=7), "state.k"),
        (replace(saved, k=True), "state.k"),
    ):
        with pytest.raises(ValueError, match=match):
            sim.set_state(bad)


def test_one_action_map_default_for_the_env_and_the_baseline():
    import inspect

    from uuvpid.interop import baseline
    from uuvpid.interop.action_maps import DEFAULT_ACTION_MAP

    assert DEFAULT_ACTION_MAP == "log"
    assert E.SetpointEnv(episode_steps=2).action_map == DEFAULT_ACTION_MAP
    for f in (baseline.train_baseline, baseline.train_agent):
        assert inspect.signature(f).parameters["action_map"].default == DEFAULT_ACTION_MAP
    # where no map applies, the default is the identity (linear): no error for the other modes
    assert E.SetpointEnv(action_mode="wrench").action_map == "linear"
    assert E.SetpointEnv(**RAW).action_map == "linear"
    assert E.SetpointEnv(positive_actions=True).action_map == "linear"
    with pytest.raises(TypeError, match="unexpected option.*'episode_step'"):
        E.SetpointEnv(episode_step=3)
