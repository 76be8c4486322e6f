"""Scenario loading/validation and sample_episode against the EpisodeSpec contract."""

import dataclasses

import numpy as np
import pytest

from cc_rl import kinematics
from cc_rl.config import ArmConfig, SensorConfig
from cc_rl.scenarios import (
    SCENARIOS,
    EpisodeSpec,
    Scenario,
    is_avoidable,
    load_scenario,
    resolve_sensor,
    sample_episode,
    true_position,
)

ARM = ArmConfig()
T, K = 120, 3
CONTRACT = {
    "q_true0": ((3,), np.float64),
    "q_hat0": ((3,), np.float64),
    "goal": ((3,), np.float64),
    "obstacle_radius": ((K,), np.float64),
    "obstacle_present": ((K,), np.bool_),
    "obstacle_pos": ((T + 1, K, 3), np.float64),
    "obstacle_vel": ((T + 1, K, 3), np.float64),
    "tip_noise": ((T, 3), np.float64),
    "reading_missing": ((T,), np.bool_),
    "obstacle_pos_noise": ((T + 1, K, 3), np.float64),
    "obstacle_vel_noise": ((T + 1, K, 3), np.float64),
}


def _spec(name, seed, T=T):
    return sample_episode(np.random.default_rng(seed), load_scenario(name), ARM, max_steps=T, max_obstacles=K)


def test_fields_exactly_the_contract():
    names = {f.name for f in dataclasses.fields(EpisodeSpec)}
    assert names == set(CONTRACT) | {"true_tendon_distance_m", "true_length_scale"}


@pytest.mark.parametrize("name", SCENARIOS)
def test_shapes_dtypes_limits_determinism(name):
    a, b, c = _spec(name, 7), _spec(name, 7), _spec(name, 8)
    for f, (shape, dtype) in CONTRACT.items():
        va = getattr(a, f)
        assert va.shape == shape and va.dtype == dtype, f
        np.testing.assert_array_equal(va, getattr(b, f), err_msg=f)
    assert isinstance(a.true_tendon_distance_m, float) and isinstance(a.true_length_scale, float)
    assert not np.array_equal(a.tip_noise, c.tip_noise)
    assert np.all(a.q_true0 >= ARM.tendon_min_m) and np.all(a.q_true0 <= ARM.tendon_max_m)
    assert np.all(a.q_hat0 >= ARM.tendon_min_m) and np.all(a.q_hat0 <= ARM.tendon_max_m)
    assert np.all(a.obstacle_radius[~a.obstacle_present] == 0) and np.all(a.obstacle_radius[a.obstacle_present] > 0)
    assert np.all(a.obstacle_pos_noise[:, ~a.obstacle_present] == 0)
    # Velocities are the finite differences of positions (linear paths; bounce reflections excluded).
    p = a.obstacle_present
    fd = np.diff(a.obstacle_pos[:, p], axis=0) / ARM.dt_s
    same = np.sign(a.obstacle_vel[1:, p]) == np.sign(a.obstacle_vel[:-1, p])
    np.testing.assert_allclose(fd[same], a.obstacle_vel[:-1, p][same], atol=1e-9)


def _clearance_all_steps(spec, q, n=101):
    body = true_position(q, np.linspace(0, 1, n), spec.true_tendon_distance_m, spec.true_length_scale)  # (n, 3)
    out = np.inf
    for k in np.where(spec.obstacle_present)[0]:
        d = np.linalg.norm(spec.obstacle_pos[:, k, None, :] - body[None], axis=-1).min(axis=1)
        out = min(out, (d - spec.obstacle_radius[k] - ARM.body_radius_m).min())
    return out


@pytest.mark.parametrize("name", SCENARIOS)
def test_avoidable_and_initially_clear_many_seeds(name):
    sc = load_scenario(name)
    grid = np.stack(np.meshgrid(*[np.linspace(ARM.tendon_min_m, ARM.tendon_max_m, 5)] * 3, indexing="ij"), -1).reshape(-1, 3)
    for seed in range(12):
        spec = sample_episode(np.random.default_rng(seed), sc, ARM, max_steps=400, max_obstacles=K)
        assert is_avoidable(spec, ARM, margin_m=sc.avoid_margin_m)
        # Independent check with dense point sampling (101 points), every step, same grid + start.
        best = max(_clearance_all_steps(spec, q) for q in np.vstack([spec.q_true0, grid]))
        assert best >= sc.avoid_margin_m - 1e-9
        # Initial true body clear; the base (origin) never approached.
        body0 = true_position(spec.q_true0, np.linspace(0, 1, 101), spec.true_tendon_distance_m, spec.true_length_scale)
        for k in np.where(spec.obstacle_present)[0]:
            d0 = np.linalg.norm(body0 - spec.obstacle_pos[0, k], axis=1).min()
            assert d0 - spec.obstacle_radius[k] - ARM.body_radius_m >= sc.obstacles.initial_clearance_m[0] - 1e-9
            dbase = np.linalg.norm(spec.obstacle_pos[:, k], axis=1).min()
            assert dbase >= spec.obstacle_radius[k] + ARM.body_radius_m + sc.avoid_margin_m


def test_is_avoidable_detects_unavoidable():
    spec = _spec("paper-body", 0, T=400)
    # An obstacle sitting on the axis at mid height for the whole episode cannot be avoided.
    pos = spec.obstacle_pos.copy()
    pos[:, 0] = [0.0, 0.0, 0.05]
    bad = dataclasses.replace(spec, obstacle_pos=pos)
    assert not is_avoidable(bad, ARM)
    assert is_avoidable(spec, ARM)


def test_paper_scenarios_follow_the_paper():
    for name in ("paper-tip", "paper-body"):
        s = _spec(name, 3, T=400)
        assert s.obstacle_present.sum() == 1
        np.testing.assert_allclose(s.obstacle_radius[0], 0.005)
        np.testing.assert_allclose(np.linalg.norm(s.obstacle_vel[:, 0], axis=1), 0.04)
        goal_nominal = kinematics.position(load_scenario(name).goal.q_m)
        assert np.linalg.norm(s.goal - goal_nominal) < 0.006
        assert s.true_tendon_distance_m == ARM.tendon_distance_m and s.true_length_scale == 1.0
    tip = np.mean([_spec("paper-tip", i, T=400).obstacle_pos[0, 0, 2] for i in range(5)])
    body = np.mean([_spec("paper-body", i, T=400).obstacle_pos[0, 0, 2] for i in range(5)])
    assert tip > 0.085 and 0.035 < body < 0.065


def test_transient_and_mismatch_settings():
    s = _spec("transient", 1)
    off = np.abs(s.q_hat0 - s.q_true0)
    assert np.all(off >= 0.004 - 1e-12) and np.all(off <= 0.008 + 1e-12)
    ms = [_spec("mismatch", i, T=400) for i in range(10)]
    d = np.array([m.true_tendon_distance_m for m in ms]) / ARM.tendon_distance_m
    sc = np.array([m.true_length_scale for m in ms])
    assert np.all((d >= 0.9) & (d <= 1.1)) and np.all((sc >= 0.9) & (sc <= 1.1)) and d.std() > 0
    miss = np.mean([m.reading_missing.mean() for m in ms])
    assert 0.06 < miss < 0.14
    assert 0.0075 < np.std(np.concatenate([m.tip_noise for m in ms])) < 0.0085


def test_sensor_precedence():
    sc = load_scenario("mismatch")
    assert resolve_sensor(sc).tip_noise_std_m == 0.008  # scenario beats SensorConfig defaults
    s2 = resolve_sensor(sc, {"tip_noise_std_m": 0.001})  # explicit env kwargs beat the scenario
    assert s2.tip_noise_std_m == 0.001 and s2.missing_reading_prob == 0.1
    a = sample_episode(np.random.default_rng(0), sc, ARM, SensorConfig(tip_noise_std_m=0.0), max_steps=50)
    assert np.all(a.tip_noise == 0) and not a.reading_missing.any()  # a passed sensor is used verbatim


def test_errors_name_the_field():
    with pytest.raises(ValueError, match="paper-tip"):
        load_scenario("nope")
    with pytest.raises(ValueError, match="obstacles.speed_m_s"):
        load_scenario("random").with_overrides({"obstacles.speed_m_s": [0.08, 0.02]})
    with pytest.raises(ValueError, match="obstacles.colour"):
        load_scenario("random").with_overrides({"obstacles": {"colour": "red"}})
    with pytest.raises(ValueError, match="sensor.*tip_noise"):
        load_scenario("random").with_overrides({"sensor": {"tip_noise": 1}})
    with pytest.raises(ValueError, match="start.q_m"):
        Scenario.from_dict({"name": "x", "start": {"mode": "fixed"}})
    with pytest.raises(ValueError, match="max_obstacles"):
        sample_episode(np.random.default_rng(0), load_scenario("random"), ARM, max_steps=10, max_obstacles=2)
    with pytest.raises(ValueError, match="max_steps"):
        sample_episode(np.random.default_rng(0), load_scenario("random"), ARM)


def test_overrides_work():
    base = load_scenario("paper-tip")
    o = base.with_overrides({"obstacles": {"speed_m_s": [0.06, 0.06]}, "sensor.tip_noise_std_m": 0.002})
    assert o.obstacles.speed_m_s == (0.06, 0.06) and o.obstacles.radius_m == base.obstacles.radius_m
    assert o.sensor == {"tip_noise_std_m": 0.002} and base.sensor == {}
    s = sample_episode(np.random.default_rng(0), o, ARM, max_steps=50)
    np.testing.assert_allclose(np.linalg.norm(s.obstacle_vel[:, 0], axis=1), 0.06)
    assert Scenario.from_dict(base.to_dict()) == base
