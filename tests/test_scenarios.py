"""Scenario loading/validation and sample_episode against the EpisodeSpec contract."""

import dataclasses
import re

import numpy as np
import pytest
import yaml
from numba import njit

from cc_rl import scenarios
from cc_rl.config import ArmConfig, SensorConfig
from cc_rl.reference import kinematics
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
    "certificate_q": ((3,), np.float64),
}


def _spec(name, seed, T=T):
    return sample_episode(np.random.default_rng(seed), load_scenario(name), ARM, max_steps=T, max_obstacles=K)


def test_the_bundled_scenarios_are_the_files_of_the_scenario_folder(tmp_path):
    assert sorted(SCENARIOS) == sorted(p.stem for p in scenarios.SCENARIO_DIR.glob("*.yaml"))
    assert SCENARIOS[:2] == ("paper-tip", "paper-body")  # the paper's set-ups lead every table
    for name in ("random", "zz-new", "a-new", "paper-tip"):
        (tmp_path / f"{name}.yaml").write_text("name: x\n")
    (tmp_path / "notes.txt").write_text("not a scenario\n")
    assert scenarios.schema.bundled_scenarios(tmp_path) == ("paper-tip", "random", "a-new", "zz-new")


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


def _certificate_clearance(spec, arm=ARM, n=101):
    """Clearance (m) of the certificate's move-and-hold trajectory over every step, recomputed here with
    a dense true body (n points) and the tendons stepped as the env steps them."""
    q, target = spec.q_true0.copy(), spec.certificate_q
    vstep = arm.max_tendon_speed_m_s * arm.dt_s
    out = np.inf
    xi = np.linspace(0, 1, n)
    for t in range(spec.obstacle_pos.shape[0]):
        assert np.all(q >= arm.tendon_min_m - 1e-15) and np.all(q <= arm.tendon_max_m + 1e-15)
        body = true_position(q, xi, spec.true_tendon_distance_m, spec.true_length_scale)
        for k in np.where(spec.obstacle_present)[0]:
            d = np.linalg.norm(body - spec.obstacle_pos[t, k], axis=1).min()
            out = min(out, d - spec.obstacle_radius[k] - arm.body_radius_m)
        q = q + np.clip(target - q, -vstep, vstep)  # at most the motor limit per step
    return out


#: A scenario of this test's own with spheres far faster than the arm (0.2-0.3 m/s).
FAST = ("random", {"obstacles.speed_m_s": [0.2, 0.3], "obstacles.crossing_time_s": [0.3, 2.0]})


@pytest.mark.parametrize("name,overrides", [(n, None) for n in SCENARIOS] + [FAST])
def test_every_episode_carries_a_certificate_that_replays_clear(name, overrides):
    sc = load_scenario(name, overrides)
    for seed in range(12):
        spec = sample_episode(np.random.default_rng(seed), sc, ARM, max_steps=400, max_obstacles=K)
        assert is_avoidable(spec, ARM, margin_m=sc.avoid_margin_m)
        # the 11-point polyline of the search lies within 0.2 mm (its sagitta) of the dense arc
        assert _certificate_clearance(spec) >= sc.avoid_margin_m - 3e-4
        # Initial true body clear; the base (origin) never approached.
        body0 = true_position(spec.q_true0, np.linspace(0, 1, 101), spec.true_tendon_distance_m, spec.true_length_scale)
        for k in np.where(spec.obstacle_present)[0]:
            d0 = np.linalg.norm(body0 - spec.obstacle_pos[0, k], axis=1).min()
            assert d0 - spec.obstacle_radius[k] - ARM.body_radius_m >= sc.obstacles.initial_clearance_m[0] - 1e-9
            dbase = np.linalg.norm(spec.obstacle_pos[:, k], axis=1).min()
            assert dbase >= spec.obstacle_radius[k] + ARM.body_radius_m + sc.avoid_margin_m


def test_a_static_safe_configuration_is_not_enough_when_spheres_outrun_the_motors():
    """The certificate respects the motor limit: a sphere that sweeps the start body before the arm can
    leave it makes the episode unavoidable although a safe configuration exists for the rest."""
    spec = _spec("paper-tip", 0, T=400)
    body0 = true_position(spec.q_true0, np.linspace(0, 1, 21), spec.true_tendon_distance_m, spec.true_length_scale)
    pos = np.tile([0.0, 0.0, -1.0], (401, 1, 1)).astype(float)
    pos[:, 0] = body0[12] + np.array([1.0, 0.0, 0.0])  # far away ...
    pos[2:6, 0] = body0[12]  # ... except that at steps 2-5 it sits on the start body
    s2 = dataclasses.replace(spec, obstacle_pos=pos)
    assert not is_avoidable(s2, ARM)
    # with motors 100x faster the arm leaves in one step: avoidable
    fast_arm = dataclasses.replace(ARM, max_tendon_speed_m_s=2.0)
    cert = _S.avoidance_certificate(s2, fast_arm)
    assert cert is not None and not np.array_equal(cert, spec.q_true0)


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


# --------------------------------------------------------------------------------------------------
# The fast sampling path equals the plain reference code (_sample_once + _reject_reason) bit for bit
# --------------------------------------------------------------------------------------------------
from cc_rl import scenarios as _S  # noqa: E402
from cc_rl.reference.obstacles import polyline_dist2_point, polyline_distance  # noqa: E402


def _reference_sample(rng, sc, arm, T, K):
    sensor = resolve_sensor(sc)
    rejections = {}
    for _ in range(sc.max_retries):
        spec, extras = _S._sample_once(rng, sc, arm, sensor, T, K)
        reason = _S._reject_reason(spec, sc, arm, extras)
        if reason is None:
            return dataclasses.replace(spec, certificate_q=extras["certificate_q"]), rejections, extras["q_goal"]
        rejections[reason] = rejections.get(reason, 0) + 1
    raise AssertionError("reference sampler gave up")


_VARIANTS = [(n, None) for n in SCENARIOS] + [
    ("random", {"obstacles.bounce_prob": 1.0}),  # every sphere bounces (many bad bounce starts)
    ("mismatch", {"obstacles.count": [0, 2]}),  # episodes without obstacles too
]


@pytest.mark.parametrize("name,overrides", _VARIANTS)
def test_fast_sampler_is_bit_identical_to_the_reference(name, overrides):
    sc = load_scenario(name, overrides)
    arm2 = ArmConfig(body_radius_m=0.01, tendon_min_m=0.08, tendon_max_m=0.12, dt_s=0.02)
    for arm, T, seeds in ((ARM, 400, range(6)), (arm2, 90, range(2))):
        for seed in seeds:
            # two consecutive episodes from one rng: the rng is left in the same state too
            ra, rb = np.random.default_rng(seed), np.random.default_rng(seed)
            for _ in range(2):
                a, stats = _S.sample_episode_with_stats(ra, sc, arm, max_steps=T, max_obstacles=K)
                b, rej, q_goal = _reference_sample(rb, sc, arm, T, K)
                for f in dataclasses.fields(EpisodeSpec):
                    va, vb = np.asarray(getattr(a, f.name)), np.asarray(getattr(b, f.name))
                    assert va.dtype == vb.dtype and np.array_equal(va, vb), (name, seed, f.name)
                assert stats["rejections"] == rej and np.array_equal(stats["q_goal"], q_goal)
                assert ra.bit_generator.state == rb.bit_generator.state


def test_compiled_position_is_kinematics_position_bitwise():
    rng = np.random.default_rng(0)
    q = rng.uniform(0.08, 0.12, (300, 3))
    q[:40] = 0.1 + rng.uniform(-2e-4, 2e-4, (40, 3))  # nearly straight: the series branch
    q[40] = 0.1  # straight
    out = np.empty(3)
    for i, qi in enumerate(q):
        xi = float(rng.uniform(0.0, 1.0)) if i % 3 else 1.0
        d = float(rng.uniform(0.012, 0.015))
        _S._position_exact_nb(qi[0], qi[1], qi[2], xi, d, 2.0, 3.0, out)
        assert np.array_equal(out, kinematics.position(qi, xi, d)), i


@njit
def _numba_draws(rng, n):
    out = np.empty((n, 12))
    for i in range(n):
        out[i, 0] = rng.uniform(0.2, 0.7)
        out[i, 1] = rng.integers(0, 2)
        out[i, 2] = rng.integers(1, 2)  # a one-value range: no draw at all
        out[i, 3] = rng.integers(1, 4)
        out[i, 4] = rng.random()
        out[i, 5:8] = rng.uniform(-1e-3, 1e-3, 3)
        out[i, 8:10] = rng.integers(0, 2, 3)[:2]
        out[i, 10] = rng.standard_normal((2, 1))[1, 0]
        out[i, 11] = rng.uniform(0.0, 0.0)  # a zero-width range still consumes a draw
    return out


def test_numba_generator_draws_are_numpys():
    # The compiled sampler rests on this: numba's Generator methods give numpy's numbers, in order.
    ra, rb = np.random.default_rng(11), np.random.default_rng(11)
    got = _numba_draws(ra, 3000)
    want = np.array(
        [
            [
                rb.uniform(0.2, 0.7),
                rb.integers(0, 2),
                rb.integers(1, 2),
                rb.integers(1, 4),
                rb.random(),
                *rb.uniform(-1e-3, 1e-3, 3),
                *rb.integers(0, 2, 3)[:2],
                rb.standard_normal((2, 1))[1, 0],
                rb.uniform(0.0, 0.0),
            ]
            for _ in range(3000)
        ]
    )
    assert np.array_equal(got, want)
    assert ra.bit_generator.state == rb.bit_generator.state


def test_decision_kernels_agree_with_numpy_far_below_the_guard():
    # The compiled bodies/distances only decide accept/reject, and only when every value is more than
    # _GUARD_M from its threshold; they must therefore agree with the numpy reference far closer.
    rng = np.random.default_rng(1)
    q = rng.uniform(0.085, 0.115, (60, 3))
    q[0] = 0.1
    for d, s in ((ARM.tendon_distance_m, 1.0), (0.0125, 0.93)):
        xi = np.linspace(0.0, 1.0, 21)
        fast = np.empty((len(q), len(xi), 3))
        _S._true_points_nb(q, xi, d, s, fast)
        ref = true_position(q[:, None, :], xi, d, s)
        assert np.max(np.abs(fast - ref)) < 1e-15
        centres = rng.uniform(-0.1, 0.1, (50, 3)) + [0, 0, 0.05]
        dist = np.sqrt([[polyline_dist2_point(ref, c, *p) for p in centres] for c in range(len(q))])
        assert np.max(np.abs(dist - polyline_distance(ref, centres))) < 1e-15
    assert _S._GUARD_M >= 1e4 * 1e-15


def _same_certificate(a, b):
    return (a is None and b is None) or (a is not None and b is not None and np.array_equal(a, b))


def test_fast_certificate_matches_the_reference_on_perturbed_specs():
    rng = np.random.default_rng(2)
    n_false = 0
    for name in ("random", "mismatch", "paper-body"):
        sc = load_scenario(name)
        for seed in range(4):
            spec = _spec(name, seed, T=400)
            for _ in range(6):
                # shift the obstacles towards the base: sometimes still avoidable, sometimes not
                pos = spec.obstacle_pos * rng.uniform(0.2, 1.0) + rng.normal(0, 0.01, 3)
                s2 = dataclasses.replace(spec, obstacle_pos=pos)
                for m in (0.0, sc.avoid_margin_m, 0.01):
                    got = _S.avoidance_certificate(s2, ARM, margin_m=m)
                    assert _same_certificate(got, _S._certificate_reference(s2, ARM, margin_m=m))
                    n_false += got is None
    assert n_false > 0


#: Spheres fast enough that every step of the held phase is checked (stride 1: 5-10 mm per step).
FAST_SPHERES = {"obstacles.speed_m_s": [0.2, 0.4]}


@pytest.mark.parametrize("name, overrides", [(n, None) for n in SCENARIOS] + [("random", FAST_SPHERES)])
def test_certificate_from_the_last_blocker_decides_as_the_scan_in_time_order(name, overrides):
    # The compiled certificate checks a held target first against the centre that blocked the last
    # target. A verdict is a minimum over all centres, so every answer (first clear target, none, or
    # undecided) must be the plain time-order scan's: on 2,000 candidates, drawn episodes with their
    # spheres pulled towards the base by a random factor (many then not avoidable).
    rng = np.random.default_rng(3)
    sc = load_scenario(name, overrides)
    sampler = scenarios.EpisodeSampler(sc, ARM, resolve_sensor(sc), 400, K)
    answers = []
    while len(answers) < 2000:
        spec = sampler.sample(rng)
        for _ in range(4):
            pulled = dataclasses.replace(spec, obstacle_pos=spec.obstacle_pos * rng.uniform(0.2, 1.0) + rng.normal(0, 0.01, 3))
            fast = _S.compiled._certify_spec(pulled, ARM, sc.avoid_margin_m, 125, 0.002)
            assert fast == _S.compiled._certify_spec(pulled, ARM, sc.avoid_margin_m, 125, 0.002, from_last_blocker=False)
            answers.append(fast[0])
    assert answers.count(-1) >= 100 and answers.count(1) >= 100  # both answers are exercised


@pytest.mark.parametrize("name", ["random", "mismatch", "transient"])
def test_undecided_draws_fall_back_to_the_reference(name, monkeypatch):
    # With a huge guard every compiled decision is 'undecided': the reference judges every draw.
    monkeypatch.setattr(_S.compiled, "GUARD_M", 0.05)
    sc = load_scenario(name)
    for seed in range(3):
        a, stats = _S.sample_episode_with_stats(np.random.default_rng(seed), sc, ARM, max_steps=200, max_obstacles=K)
        b, rej, _ = _reference_sample(np.random.default_rng(seed), sc, ARM, 200, K)
        assert stats["rejections"] == rej
        for f in dataclasses.fields(EpisodeSpec):
            assert np.array_equal(getattr(a, f.name), getattr(b, f.name)), f.name
        assert _same_certificate(_S.avoidance_certificate(a, ARM), _S._certificate_reference(a, ARM))


def test_fixed_tendon_lengths_outside_the_arm_limits_are_refused_not_clipped():
    sc = load_scenario("paper-tip", {"start.q_m": [100.0, 108.12, 91.88]})  # written in mm by mistake
    with pytest.raises(
        ValueError, match=r"start\.q_m = \[100\.0, 108\.12, 91\.88\] lies outside the arm's tendon limits \[0\.085, 0\.115\] m"
    ):
        sample_episode(np.random.default_rng(0), sc, ARM, max_steps=50)
    sc = load_scenario("paper-body", {"goal.q_m": [0.09, 0.1, 0.2]})
    with pytest.raises(ValueError, match=r"goal\.q_m"):
        _S.EpisodeSampler(sc, ARM, None, 50)
    sample_episode(np.random.default_rng(0), load_scenario("paper-tip"), ARM, max_steps=50)  # the bundled ones are inside


def _impossible(max_retries):
    """random with obstacles that start at 30-31 mm and always miss by 0: no draw is ever accepted."""
    d = yaml.safe_load((scenarios.SCENARIO_DIR / "random.yaml").read_text())
    d["obstacles"].update(radius_m=[0.008, 0.008], initial_clearance_m=[0.03, 0.031], offset_m=[0.0, 0.0])
    d["max_retries"] = max_retries
    return scenarios.Scenario.from_dict(d)


def test_max_retries_has_a_documented_upper_bound():
    for bad in (0, scenarios.MAX_RETRIES_LIMIT + 1, 100_000_000, 2.5, True):
        with pytest.raises(ValueError, match=r"max_retries.*\[1, 10000\]"):
            _impossible(bad)


def test_a_slow_sampler_reports_progress_and_counts_every_rejection(capsys, monkeypatch):
    monkeypatch.setattr(scenarios.sampler, "_PROGRESS_AFTER_S", 0.0)
    arm = ArmConfig()
    sampler = scenarios.EpisodeSampler(_impossible(2_500), arm, None, 400)
    with pytest.raises(RuntimeError, match=r"no acceptable episode in 2500 draws") as e:
        sampler.sample(np.random.default_rng(0))
    counts = [int(c) for c in re.findall(r"'\w+': (\d+)", str(e.value))]
    assert sum(counts) == 2_500  # the chunks' rejections add up to every draw
    err = capsys.readouterr().err
    assert "1000/2500 draws rejected so far" in err and "2000/2500 draws rejected so far" in err


def test_chunked_draws_are_the_same_stream_as_one_call(monkeypatch):
    """Draws one kernel call at a time give the same episodes, rejections and generator state as one call."""
    arm = ArmConfig()
    sc = dataclasses.replace(scenarios.load_scenario("random"), max_retries=200)
    whole = scenarios.EpisodeSampler(sc, arm, None, 400)
    r1 = np.random.default_rng(5)
    a = [whole.sample_with_stats(r1) for _ in range(20)]
    monkeypatch.setattr(scenarios.sampler, "_RETRY_CHUNK", 1)
    r2 = np.random.default_rng(5)
    b = [whole.sample_with_stats(r2) for _ in range(20)]
    assert r1.bit_generator.state == r2.bit_generator.state
    for (sa, ea), (sb, eb) in zip(a, b):
        assert np.array_equal(sa.obstacle_pos, sb.obstacle_pos) and np.array_equal(sa.q_true0, sb.q_true0)
        assert ea["rejections"] == eb["rejections"]
    assert any(e["rejections"] for _, e in a)  # some episodes needed several draws: the chunks were exercised
