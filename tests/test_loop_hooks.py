"""The closed loop's hooks (docs/architecture.md §9): the thruster manager on the model's data,
per-thruster efficiency, per-episode plants with a scheduled event, and the logged thrust."""

from __future__ import annotations

import numpy as np
import pytest

from uuvpid.control.closed_loop import LoopStepper, rollout
from uuvpid.control.controllers import LyapunovPID
from uuvpid.physics.scenarios import Episodes, PlantSchedule, sample_episodes
from uuvpid.physics.thrusters import thrust
from uuvpid.physics.vehicle import Thruster, load_vehicle, vehicle_from_dict


@pytest.fixture(scope="module")
def plant():
    return load_vehicle("rexrov2")


@pytest.fixture(scope="module")
def episodes(plant):
    return sample_episodes("actuator_noise_current", 3, 40, plant, np.random.default_rng(4))


# --- efficiency -----------------------------------------------------------------------------


def test_efficiency_is_read_validated_and_written_back(plant):
    d = plant.to_dict()
    assert all("efficiency" not in t for t in d["thrusters"])  # 1 is not written
    d["thrusters"][2]["efficiency"] = 0.25
    v = vehicle_from_dict(d, "v")
    assert v.efficiency.tolist() == [1.0, 1.0, 0.25, 1.0, 1.0, 1.0]
    assert v.to_dict()["thrusters"][2]["efficiency"] == 0.25
    assert vehicle_from_dict(v.to_dict()).efficiency.tolist() == v.efficiency.tolist()
    for bad in (2.5, -0.1, "1", True, float("nan")):
        d["thrusters"][2]["efficiency"] = bad
        with pytest.raises(
            ValueError,
            match=r"v: thrusters\[2\]\.efficiency: expected a number in \[0, 2\]",
        ):
            vehicle_from_dict(d, "v")
    with pytest.raises(ValueError, match="efficiency"):
        Thruster(np.zeros(3), np.array([1.0, 0, 0]), 10.0, 0.1, 1.0, efficiency=3.0)
    with pytest.raises(ValueError, match="efficiency: expected a number or 6 numbers"):
        plant.with_efficiency(np.ones(4))


def test_produced_thrust_scales_with_efficiency_and_a_failed_thruster_gives_none(plant):
    e = np.array([1.0, 0.0, 0.5, 2.0, 1.0, 0.75])
    w = np.array([30.0, -40.0, 50.0, -10.0, 0.0, 20.0])
    ref = thrust(plant, w)
    got = thrust(plant.with_efficiency(e), w)
    np.testing.assert_allclose(got, e * ref, rtol=1e-15)  # (e k) |w| w against e (k |w| w)
    assert got[1] == 0.0
    assert np.array_equal(thrust(plant.with_efficiency(1.0), w), ref)


def test_a_copy_of_the_plant_with_efficiency_one_is_bit_identical(plant, episodes):
    k = LyapunovPID.naive().kernel(3)
    a = rollout(plant, k, episodes, log=2)
    b = rollout(plant.with_efficiency(1.0), k, episodes, model=plant, log=2)
    for f in ("cost", "eta", "tau_cmd", "thrust", "V", "margins"):
        assert np.array_equal(getattr(a, f), getattr(b, f)), f


# --- the thruster manager runs on the model -------------------------------------------------


def test_rotor_set_points_come_from_the_model(plant, episodes):
    """A model with half the forward limits clips the commands there, whatever the plant's."""
    d = plant.to_dict()
    for t in d["thrusters"]:
        t["max_thrust"] = 0.5 * t["max_thrust"]
    model = vehicle_from_dict(d, "half")
    r = rollout(plant, LyapunovPID.naive().kernel(3), episodes, model=model, log=1)
    assert np.all(r.thrust <= model.max_thrust + 1e-12)
    assert np.any(np.isclose(r.thrust, model.max_thrust))


# --- logged thrust --------------------------------------------------------------------------


def test_logged_thrust_is_the_saturated_allocation_of_the_command(plant, episodes):
    r = rollout(plant, LyapunovPID.naive().kernel(3), episodes, log=1)
    ref = np.einsum("ij,btj->bti", plant.allocation_pinv, r.tau_cmd) + episodes.actuator
    ref = np.clip(ref, -plant.max_thrust_reverse, plant.max_thrust)
    np.testing.assert_allclose(r.thrust, ref, rtol=1e-12, atol=1e-9)
    assert rollout(plant, LyapunovPID.naive().kernel(3), episodes, log=0).thrust is None


def test_stepper_thrust_matches_the_rollout(plant, episodes):
    r = rollout(plant, LyapunovPID.naive().kernel(3), episodes, log=1)
    ls = LoopStepper(plant, LyapunovPID.naive(), 3)
    ls.reset(episodes)
    for k in range(episodes.steps):
        out = ls.step(np.zeros((3, 19)))
        assert np.array_equal(out["thrust"], r.thrust[:, k])
        assert np.array_equal(out["tau_cmd"], r.tau_cmd[:, k])


# --- per-episode plants ---------------------------------------------------------------------


def test_scheduled_plant_changes_from_its_event_step_on(plant, episodes):
    failed = plant.with_efficiency([0.0, 1, 1, 1, 1, 1], name="failed")
    k = LyapunovPID.naive().kernel(3)
    base = rollout(plant, k, episodes, log=2)
    ep = episodes.with_plants([PlantSchedule(plant), PlantSchedule(plant, failed, 15), PlantSchedule(failed)])
    r = rollout(plant, k, ep, log=2)
    assert np.array_equal(r.eta[0], base.eta[0])  # episode 0: the same plant
    assert np.array_equal(r.eta[1, :16], base.eta[1, :16])  # steps 0..14 on the plant
    assert not np.array_equal(r.eta[1, 16], base.eta[1, 16])  # step 15's period on `failed`
    alone = rollout(failed, LyapunovPID.naive().kernel(1), episodes.take([2]), model=plant, log=2)
    assert np.array_equal(r.eta[2], alone.eta[0]) and r.cost[2] == alone.cost[0]
    # the stepper honours the same schedule, step for step
    ls = LoopStepper(plant, LyapunovPID.naive(), 3)
    ls.reset(ep)
    for j in range(ep.steps):
        out = ls.step(np.zeros((3, 19)))
        assert np.array_equal(out["thrust"], r.thrust[:, j])
        assert np.array_equal(ls.eta, r.eta[:, j + 1])


def test_episodes_helpers_carry_the_plants(plant, episodes):
    s = [
        PlantSchedule(plant),
        PlantSchedule(plant, plant.with_efficiency(0.5), 3),
        PlantSchedule(plant),
    ]
    ep = episodes.with_plants(s)
    assert ep.take([2, 1]).plants == (s[2], s[1])
    assert ep.take(slice(0, 2)).plants == (s[0], s[1])
    assert ep.repeat(2).plants == tuple(s + s) and ep.repeat(2).batch == 6
    assert Episodes.concat([ep, ep.take([0])]).plants == (*s, s[0])
    assert episodes.repeat(2).plants is None
    with pytest.raises(ValueError, match="some have plants"):
        Episodes.concat([ep, episodes])
    with pytest.raises(ValueError, match="plants: expected 3 PlantSchedule"):
        episodes.with_plants(s[:2])
    assert s[1].from_step(2) == PlantSchedule(s[1].plant, s[1].after, 1) or s[1].from_step(2).event_step == 1
    assert s[1].from_step(5).after is None and s[1].from_step(5).plant is s[1].after
    assert s[1].at(2) is plant and s[1].at(3) is s[1].after


def test_plant_schedule_rejects_bad_fields(plant):
    with pytest.raises(ValueError, match="event_step: expected an integer >= 0"):
        PlantSchedule(plant, plant, -1)
    with pytest.raises(ValueError, match="event_step: must be -1 without"):
        PlantSchedule(plant, None, 4)
    with pytest.raises(ValueError, match="plant: expected a Vehicle"):
        PlantSchedule("rexrov2")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="after: 8 thrusters, the plant has 6"):
        PlantSchedule(plant, load_vehicle("bluerov2-heavy"), 2)


def test_a_plant_with_other_thrusters_than_the_model_is_refused(plant, episodes):
    other = load_vehicle("bluerov2-heavy")
    ep = episodes.with_plants([PlantSchedule(plant)] * 2 + [PlantSchedule(other)])
    with pytest.raises(
        ValueError,
        match=r"episodes.plants\[2\].plant: 8 thrusters, the controller's model has 6",
    ):
        rollout(plant, LyapunovPID.naive().kernel(3), ep)


# --- controlled DOFs ------------------------------------------------------------------------


def test_dof_mask_of_ones_is_bit_identical_and_a_passive_dof_has_no_error(plant, episodes):
    from uuvpid.control.controllers import loop_options

    k = LyapunovPID.naive().kernel(3)
    a = rollout(plant, k, episodes, log=2)
    b = rollout(plant, loop_options(k, dof_mask=np.ones(6), filter_gain=1.0), episodes, log=2)
    for f in ("cost", "eta", "tau_cmd", "thrust", "V", "margins"):
        assert np.array_equal(getattr(a, f), getattr(b, f)), f
    mask = np.array([1.0, 1, 1, 1, 1, 0])  # yaw passive
    r = rollout(plant, loop_options(k, dof_mask=mask), episodes, log=1)
    e = r.eta[:, 1:].copy()
    e[..., 3:] = (e[..., 3:] + np.pi) % (2 * np.pi) - np.pi
    np.testing.assert_allclose(r.cost, (e**2 @ mask).sum(axis=1) / 5.0, rtol=1e-12)
    ls = LoopStepper(plant, LyapunovPID.naive(), 3, dof_mask=mask)
    ls.reset(episodes)
    for j in range(episodes.steps):
        out = ls.step(np.zeros((3, 19)))
        assert np.array_equal(out["tau_cmd"], r.tau_cmd[:, j])
    assert np.all(ls.get_state().integral[:, 5] == 0.0) and np.all(ls.get_state().integral[:, 0] != 0.0)


def test_loop_options_reject_bad_values(plant):
    from uuvpid.control.controllers import loop_options

    k = LyapunovPID.naive().kernel(2)
    for bad in (np.ones(5), [1, 1, 1, 1, 1, 0.5], np.zeros(6)):
        with pytest.raises(ValueError, match="dof_mask: expected 6 zeros and ones"):
            loop_options(k, dof_mask=bad)
    for bad in (0.0, [0.5, -1.0], np.nan, [0.1, 0.2, 0.3]):
        with pytest.raises(ValueError, match="filter_gain"):
            loop_options(k, filter_gain=bad)
    assert loop_options(k, filter_gain=[0.5, 2.0]).filter_gain.tolist() == [0.5, 2.0]


# --- pose filter ----------------------------------------------------------------------------


def test_compiled_filter_matches_its_numpy_twin():
    from uuvpid._jit import njit
    from uuvpid.control.pose_filter import _filter_update, filter_step

    @njit(cache=False)
    def run(eta_hat, nu_prev, eta_m, nu_m, gain, dt):
        out = eta_hat.copy()
        for b in range(out.shape[0]):
            _filter_update(out[b], nu_prev[b], eta_m[b], nu_m[b], gain[b], dt, np.empty((6, 6)))
        return out

    rng = np.random.default_rng(2)
    B = 50
    eta_hat = np.concatenate([rng.normal(0, 3, (B, 3)), rng.uniform(-3.5, 3.5, (B, 3)) * [1, 0.4, 1]], 1)
    eta_hat[0] = np.nan  # a filter not started
    nu_prev, nu_m = rng.normal(0, 0.5, (B, 6)), rng.normal(0, 0.5, (B, 6))
    eta_m = eta_hat + rng.normal(0, 0.1, (B, 6))
    eta_m[:5, 5] += 2 * np.pi  # the angle innovation is wrapped
    eta_m[0] = rng.normal(0, 1, 6)
    gain = rng.uniform(0.05, 0.95, B)
    a = run(eta_hat, nu_prev, eta_m, nu_m, gain, 0.05)
    b = filter_step(eta_hat, nu_prev, eta_m, nu_m, gain, 0.05)
    np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12)
    assert np.array_equal(a[0], eta_m[0])
    assert np.all(np.abs(a[1:5, 5] - eta_hat[1:5, 5]) < 1.0)  # not dragged by 2 pi
    # the equation, by hand, for one row
    from uuvpid.physics.kinematics import jacobian

    pred = eta_hat[10] + 0.05 * jacobian(eta_hat[10]) @ (0.5 * (nu_prev[10] + nu_m[10]))
    np.testing.assert_allclose(a[10], pred + gain[10] * (eta_m[10] - pred), rtol=1e-12)
    assert np.array_equal(filter_step(eta_hat, nu_prev, eta_m, nu_m, 1.0, 0.05), eta_m)


def test_pose_filter_smooths_the_command_and_the_stepper_follows_the_rollout(plant):
    from uuvpid.control.controllers import loop_options

    ep = sample_episodes("sensor_noise", 2, 60, plant, np.random.default_rng(8))
    k = LyapunovPID.naive().kernel(2)
    off = rollout(plant, k, ep, log=1)
    on = rollout(plant, loop_options(k, filter_gain=0.2), ep, log=1)
    jitter = lambda r: np.std(np.diff(r.tau_cmd, axis=1))  # noqa: E731
    assert jitter(on) < 0.5 * jitter(off)
    ls = LoopStepper(plant, LyapunovPID.naive(), 2, filter_gain=0.2)
    ls.reset(ep)
    for j in range(ep.steps):
        out = ls.step(np.zeros((2, 19)))
        assert np.array_equal(out["tau_cmd"], on.tau_cmd[:, j])
    assert np.array_equal(ls.eta, on.eta[:, -1])


# --- bounded least-squares allocation -------------------------------------------------------


def _with_allocation(v, **table):
    d = v.to_dict()
    d["allocation"] = table
    return vehicle_from_dict(d, v.name)


@pytest.mark.parametrize("name, weights", [("rexrov2", (1.0, 1.0)), ("bluerov2-heavy", (1.0, 4.0))])
def test_bounded_ls_matches_scipy_lsq_linear(name, weights):
    from scipy.optimize import lsq_linear

    from uuvpid.physics.allocation import allocate_forces

    v = _with_allocation(
        load_vehicle(name),
        method="bounded_ls",
        force_weight=weights[0],
        torque_weight=weights[1],
    )
    w = v.allocation_spec.weights
    A = w[:, None] * v.allocation
    lo, hi = -v.max_thrust_reverse, v.max_thrust
    rng = np.random.default_rng(5)
    scale = np.abs(v.allocation) @ v.max_thrust
    taus = rng.normal(0, 1, (200, 6)) * scale * rng.uniform(0.05, 2.0, (200, 1))
    got = allocate_forces(v, taus)
    unique = v.n_thrusters == 6
    for tau, f in zip(taus, got):
        ref = lsq_linear(A, w * tau, bounds=(lo, hi), method="bvls", tol=1e-14).x
        assert np.all(f >= lo) and np.all(f <= hi)
        r_f, r_ref = np.sum((A @ f - w * tau) ** 2), np.sum((A @ ref - w * tau) ** 2)
        assert r_f <= r_ref * (1 + 1e-9) + 1e-15 * np.sum((w * tau) ** 2)
        if unique:
            np.testing.assert_allclose(f, ref, rtol=1e-7, atol=1e-7 * hi.max())
    # unsaturated commands: the pseudo-inverse's forces (the solver starts there), to rounding
    small = taus[:20] * 1e-3
    pinv = np.einsum("ij,bj->bi", v.allocation_pinv, small)
    assert np.all(np.abs(pinv) < hi)
    np.testing.assert_allclose(
        allocate_forces(v, small), allocate_forces(load_vehicle(name), small), rtol=1e-9, atol=1e-9 * hi.max()
    )


def test_allocation_table_is_validated_and_round_trips(plant):
    v = _with_allocation(plant, method="bounded_ls", torque_weight=2.0)
    assert v.allocation_spec.method == "bounded_ls" and v.allocation_spec.weights.tolist() == [
        1,
        1,
        1,
        2,
        2,
        2,
    ]
    assert vehicle_from_dict(v.to_dict()).allocation_spec == v.allocation_spec
    assert "allocation" not in plant.to_dict()
    for table, msg in (
        (
            {"method": "qp"},
            r"v: allocation\.method: expected one of 'pinv_clip', 'bounded_ls', got 'qp'",
        ),
        (
            {"force_weight": -1.0},
            r"allocation\.force_weight: expected a finite number > 0",
        ),
        (
            {"torque_weight": "2"},
            r"allocation\.torque_weight: expected a finite number > 0",
        ),
        ({"weights": 1.0}, r"allocation\.unknown key\(s\): weights"),
    ):
        d = plant.to_dict()
        d["allocation"] = table
        with pytest.raises(ValueError, match=msg):
            vehicle_from_dict(d, "v")
    d = plant.to_dict()
    d["allocation"] = "bounded_ls"
    with pytest.raises(ValueError, match="v: allocation: expected a table"):
        vehicle_from_dict(d, "v")


def test_a_bounded_ls_model_allocates_in_the_loop(plant, episodes):
    model = _with_allocation(plant, method="bounded_ls")
    k = LyapunovPID.naive().kernel(3)
    a = rollout(plant, k, episodes, log=1)
    b = rollout(plant, k, episodes, model=model, log=1)
    assert np.all(b.thrust <= plant.max_thrust) and np.all(b.thrust >= -plant.max_thrust_reverse)
    assert np.all(np.isfinite(b.cost))
    sat = np.any(np.abs(a.thrust) >= plant.max_thrust - 1e-9, axis=2)  # steps with a clip
    same = ~sat
    # until the first saturation the forces are the pseudo-inverse's (to rounding: bounded_ls
    # adds the noise after the allocation, pinv_clip sums it first)
    first = np.argmax(sat, axis=1)
    for i in range(3):
        n0 = first[i] if sat[i].any() else episodes.steps
        np.testing.assert_allclose(a.thrust[i, :n0], b.thrust[i, :n0], rtol=1e-9, atol=1e-9)
    assert same.any()


# --- the wrench-level stepper ---------------------------------------------------------------


def test_replaying_the_naive_pid_wrenches_reproduces_its_rollout(plant):
    from uuvpid.control.closed_loop import WrenchStepper

    failed = plant.with_efficiency([1, 1, 0.0, 1, 1, 1])
    ep = sample_episodes("actuator_noise_current", 3, 50, plant, np.random.default_rng(6))
    ep = ep.with_plants([PlantSchedule(plant), PlantSchedule(plant, failed, 20), PlantSchedule(failed)])
    r = rollout(plant, LyapunovPID.naive().kernel(3), ep, log=1)
    ws = WrenchStepper(plant, 3)
    eta_m, _ = ws.reset(ep)
    assert np.array_equal(eta_m, ep.eta0 + ep.sensor[:, 0])
    for k in range(ep.steps):
        out = ws.step(r.tau_cmd[:, k])
        assert np.array_equal(out["thrust"], r.thrust[:, k])
        assert np.array_equal(out["eta"], r.eta[:, k + 1])
    np.testing.assert_allclose(out["cost"] / ep.steps, r.cost / ep.steps, rtol=1e-12)
    assert not out["diverged"].any()
    # forces given: in the nominal scenario (no actuator noise) the logged thrust replays exactly
    nom = sample_episodes("nominal", 2, 30, plant, np.random.default_rng(1))
    rn = rollout(plant, LyapunovPID.naive().kernel(2), nom, log=1)
    ws = WrenchStepper(plant, 2)
    ws.reset(nom)
    for k in range(nom.steps):
        out = ws.step(thrust=rn.thrust[:, k])
    assert np.array_equal(out["eta"], rn.eta[:, -1]) and np.array_equal(out["cost"], rn.cost)


def test_wrench_stepper_stops_a_diverging_row_and_checks_its_input(plant):
    from uuvpid.control.closed_loop import WrenchStepper

    ep = sample_episodes("nominal", 2, 10, plant, np.random.default_rng(1))
    ws = WrenchStepper(plant, 2)
    ws.reset(ep)
    with pytest.raises(ValueError, match="exactly one of wrench"):
        ws.step()
    with pytest.raises(ValueError, match=r"wrench: expected shape \(2, 6\)"):
        ws.step(np.zeros((2, 5)))
    e0 = ep.eta0.copy()
    e0[1, 4] = 1.6  # pitch beyond the bound (the Euler angles' singularity)
    bad = Episodes(**{**ep.__dict__, "eta0": e0})
    ws.reset(bad)
    for _ in range(3):
        out = ws.step(np.full((2, 6), 1e9))  # clipped to the limits
    assert out["diverged"].tolist() == [False, True] and out["cost"][1] == np.inf
    assert np.all(np.isnan(out["eta"][1])) and np.all(np.isnan(out["thrust"][1]))
    assert np.isfinite(out["cost"][0]) and ws.diverged_step.tolist() == [-1, 0]


def test_the_config_selects_the_models_allocation(tmp_path):
    """``[vehicle] allocation`` overrides the model file's ``[allocation]`` (the plant's is never
    used), and its options are checked by name."""
    from uuvpid.config import load_config

    base = load_config("paper")
    cfg = load_config("paper", {"vehicle": {"allocation": "bounded_ls", "allocation_torque_weight": 10.0}})
    spec = cfg.vehicle.load_model().allocation_spec
    assert (spec.method, spec.force_weight, spec.torque_weight) == ("bounded_ls", 1.0, 10.0)
    assert base.vehicle.load_model().allocation_spec.method == "pinv_clip"
    assert cfg.hash() != base.hash()
    assert load_config("paper", {"vehicle": {"allocation": ""}}).hash() == base.hash()
    (tmp_path / "c.toml").write_text(cfg.to_toml(base=tmp_path))  # the table round-trips
    assert load_config(tmp_path / "c.toml").vehicle == cfg.vehicle
    for over, msg in (
        ({"allocation": "qp"}, r"vehicle\.allocation: expected 'pinv_clip' or 'bounded_ls'"),
        ({"allocation_torque_weight": 2.0}, r"vehicle\.allocation_torque_weight is only used"),
        ({"allocation": "bounded_ls", "allocation_torque_weight": 0.0}, r"vehicle\.allocation_torque_weight"),
    ):
        with pytest.raises(ValueError, match=msg):
            load_config("paper", {"vehicle": over})
