"""TendonArmAvoid-v1 / TendonArmAvoidResidual-v1: the Gymnasium contract, read as a spec."""

from __future__ import annotations

import dataclasses
import pickle
import subprocess
import sys
import warnings

import gymnasium as gym
import numpy as np
import pytest

import cc_rl  # noqa: F401  (registers the ids)
from cc_rl.config import PlannerConfig, load_tuned_planner
from cc_rl.envs.layout import decode_observation
from cc_rl.envs.tendon_arm_avoid import TendonArmAvoidEnv, TendonArmAvoidResidualEnv, default_config, resolve_config
from cc_rl.reference import planner
from cc_rl.scenarios import SCENARIOS, true_position

ENV_ID = "cc_rl/TendonArmAvoid-v1"
RES_ID = "cc_rl/TendonArmAvoidResidual-v1"


def rollout(env, actions, seed):
    obs, info = env.reset(seed=seed)
    out = [(obs, 0.0, False, False, info)]
    for a in actions:
        out.append(env.step(a))
        if out[-1][2] or out[-1][3]:
            break
    return out


def assert_same(r1, r2):
    assert len(r1) == len(r2)
    for a, b in zip(r1, r2):
        np.testing.assert_array_equal(a[0], b[0])
        assert a[1:4] == b[1:4]
        assert a[4].keys() == b[4].keys()
        for k in a[4]:
            np.testing.assert_array_equal(a[4][k], b[4][k])


# ------------------------------------------------------------------------------- checkers
@pytest.mark.parametrize("cls", [TendonArmAvoidEnv, TendonArmAvoidResidualEnv])
def test_gymnasium_env_checker_passes_without_warnings(cls):
    from gymnasium.utils.env_checker import check_env

    env = cls(scenario="random")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env, skip_render_check=True)


def test_gymnasium_env_checker_with_rgb_array_render():
    pytest.importorskip("cc_rl.envs.render")
    from gymnasium.utils.env_checker import check_env

    env = gym.make(ENV_ID, render_mode="rgb_array").unwrapped  # with a spec: also tries "human"
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        warnings.filterwarnings("ignore", message="human rendering unavailable")  # headless CI
        check_env(env)
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3
    env.close()


@pytest.mark.slow
@pytest.mark.parametrize("cls", [TendonArmAvoidEnv, TendonArmAvoidResidualEnv])
def test_sb3_env_checker_passes_without_warnings(cls):
    from stable_baselines3.common.env_checker import check_env

    env = cls(scenario="paper-body")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env, warn=True)


def test_spaces():
    env = TendonArmAvoidEnv()
    assert env.action_space == gym.spaces.Box(-1.0, 1.0, (3,), np.float32)
    assert env.observation_space.dtype == np.float32 and env.observation_space.shape == (64,)
    assert TendonArmAvoidResidualEnv().observation_space.shape == (67,)  # + the base action
    assert np.all(np.isfinite(env.observation_space.low)) and np.all(np.isfinite(env.observation_space.high))
    assert env.metadata["render_fps"] == 40 and set(env.metadata["render_modes"]) == {"human", "rgb_array"}


# ------------------------------------------------------------------------------- registration
def test_make_from_fresh_process_with_only_gymnasium_imported():
    code = (
        "import gymnasium, sys\n"
        "env = gymnasium.make('cc_rl:cc_rl/TendonArmAvoid-v1', scenario='random')\n"
        "obs, info = env.reset(seed=0)\n"
        "obs, r, te, tr, info = env.step(env.action_space.sample())\n"
        "assert obs.shape == (64,) and isinstance(r, float)\n"
        "names = [type(w).__name__ for w in [env] + [env.env, env.env.env]]\n"
        "assert 'TimeLimit' not in str(env), str(env)\n"
        "env2 = gymnasium.make('cc_rl/TendonArmAvoidResidual-v1')\n"
        "env2.reset(seed=1); env2.step([0, 0, 0])\n"
        "print('ok')\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().endswith("ok")


def test_importing_cc_rl_compiles_nothing():
    code = "import sys, cc_rl; assert 'numba' not in sys.modules and 'cc_rl.envs.core' not in sys.modules; print('ok')"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr


def test_env_truncates_itself_no_registry_time_limit():
    # gymnasium.make consumes its own ``max_episode_steps`` (adds a TimeLimit); the env's episode length
    # is task.max_episode_steps, set through config (or the flat kwarg when constructing the class)
    assert gym.spec(ENV_ID).max_episode_steps is None and gym.spec(RES_ID).max_episode_steps is None
    env = gym.make(ENV_ID, config={"task": {"max_episode_steps": 25}}, scenario="paper-tip")
    assert env.spec.max_episode_steps is None and "TimeLimit" not in str(env)
    assert TendonArmAvoidEnv(max_episode_steps=25).task.max_episode_steps == 25
    obs, _ = env.reset(seed=3)
    for t in range(1, 26):
        obs, r, te, tr, info = env.step(np.zeros(3))
        if te:
            break
        assert tr == (t == 25)


# ------------------------------------------------------------------------------- determinism, pickling
def test_determinism_under_reset_seed():
    rng = np.random.default_rng(0)
    acts = rng.uniform(-1, 1, (150, 3)).astype(np.float32)
    for cls in (TendonArmAvoidEnv, TendonArmAvoidResidualEnv):
        assert_same(rollout(cls(scenario="mismatch"), acts, 7), rollout(cls(scenario="mismatch"), acts, 7))
    o1, _ = TendonArmAvoidEnv().reset(seed=1)
    o2, _ = TendonArmAvoidEnv().reset(seed=2)
    assert not np.array_equal(o1, o2)


def test_pickle_round_trip_steps_identically():
    rng = np.random.default_rng(1)
    env = TendonArmAvoidResidualEnv(scenario="random", reward_mode="constrained")
    env.reset(seed=5)
    for _ in range(10):
        env.step(rng.uniform(-1, 1, 3))
    env2 = pickle.loads(pickle.dumps(env))
    for _ in range(100):
        a = rng.uniform(-1, 1, 3)
        r1, r2 = env.step(a), env2.step(a)
        assert_same([r1], [r2])
    # the restored env also resets identically (np_random state travelled)
    assert_same(rollout(env, [], None), rollout(env2, [], None))


# ------------------------------------------------------------------------------- bad input
@pytest.mark.parametrize("bad", [[np.nan, 0, 0], [0, np.inf, 0], [0, 0, -np.inf], [0, 0], [[0, 0, 0]], np.zeros(4), "abc"])
def test_bad_actions_raise_and_leave_state_untouched(bad):
    env = TendonArmAvoidEnv(scenario="random")
    env.reset(seed=0)
    env.step(np.full(3, 0.3))
    sim = env.sim
    before = {k: v.copy() for k, v in sim.buffers().items()}
    with pytest.raises(ValueError):
        env.step(bad)
    for k, v in sim.buffers().items():
        np.testing.assert_array_equal(before[k], v, err_msg=k)
    env.step(np.zeros(3))  # still usable


def test_out_of_range_finite_actions_are_clipped():
    env = TendonArmAvoidEnv(scenario="random")
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.array([5.0, -7.0, 0.5]))
    np.testing.assert_array_equal(info["applied_action"], [1.0, -1.0, 0.5])


def test_unknown_scenario_lists_valid_names():
    with pytest.raises(ValueError) as e:
        TendonArmAvoidEnv(scenario="nope")
    for name in SCENARIOS:
        assert name in str(e.value)


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"dt_s": -1.0}, "ArmConfig.dt_s"),
        ({"arm": {"tendon_min_m": 0.2}}, "ArmConfig.tendon_max_m"),
        ({"tip_noise_std_m": -0.001}, "SensorConfig.tip_noise_std_m"),
        ({"config": {"ekf": {"r_m2": 0.0}}}, "EKFConfig.r_m2"),
        ({"n_psp": 0}, "PlannerConfig.n_psp"),
        ({"max_episode_steps": 0}, "TaskConfig.max_episode_steps"),
    ],
)
def test_invalid_physical_parameter_names_the_field(kwargs, field):
    with pytest.raises(ValueError, match=field.replace(".", r"\.")):
        TendonArmAvoidEnv(**kwargs)


def test_unknown_config_keys_are_named():
    with pytest.raises(ValueError, match="bogus_knob"):
        TendonArmAvoidEnv(bogus_knob=1)
    with pytest.raises(ValueError, match=r"arm\.nope"):
        TendonArmAvoidEnv(config={"arm": {"nope": 1}})
    with pytest.raises(ValueError, match="residual_scale"):
        TendonArmAvoidResidualEnv(residual_scale=None)


def test_config_precedence_default_config_kwargs():
    cfg = default_config()
    assert set(cfg) == {
        "scenario",
        "max_obstacles",
        "n_body_points",
        "residual_scale",
        "base_planner",
        "shield",
        "arm",
        "sensor",
        "ekf",
        "planner",
        "task",
    }
    env = TendonArmAvoidEnv(config={"task": {"max_episode_steps": 50}, "tip_noise_std_m": 0.004}, max_episode_steps=60)
    assert env.task.max_episode_steps == 60 and env.sensor.tip_noise_std_m == 0.004
    # scenario's sensor block applies unless the user sets the field explicitly
    env = TendonArmAvoidEnv(scenario="mismatch")
    assert env.sensor.tip_noise_std_m == pytest.approx(0.008)
    env = TendonArmAvoidEnv(scenario="mismatch", tip_noise_std_m=0.001)
    assert env.sensor.tip_noise_std_m == 0.001
    assert resolve_config(repulsion_gain=2e-6)["planner"]["repulsion_gain"] == 2e-6
    # planner: the base_planner preset < explicit planner fields
    tuned = load_tuned_planner()
    assert TendonArmAvoidResidualEnv().planner == tuned  # the default base
    assert TendonArmAvoidResidualEnv(base_planner="paper").planner == PlannerConfig()
    assert TendonArmAvoidResidualEnv(base_planner="tip-only").planner == PlannerConfig(whole_body=False)
    env = TendonArmAvoidResidualEnv(base_planner="tuned", repulsion_gain=1e-6)
    assert env.planner == dataclasses.replace(tuned, repulsion_gain=1e-6)
    env = TendonArmAvoidResidualEnv(base_planner={"repulsion_gain": 3e-6, "n_psp": 4})
    assert env.planner == PlannerConfig(repulsion_gain=3e-6, n_psp=4)
    assert env.observation_space.shape == (67,)  # the observation's PSPs do not follow the base's n_psp


# ------------------------------------------------------------------------------- residual == planner
def _planner_on_obs(obs, env, pl=None):
    """A planner (default: the env's base) called directly on what the observation shows (SI units decoded)."""
    u = env.unwrapped
    seen = decode_observation(np.asarray(obs)[None], u.arm, u.sim.max_obstacles, u.sim.residual)
    return planner.planner_action(
        seen["q_hat"][0], seen["goal"][0], seen["obstacle_pos"][0], seen["obstacle_present"][0], pl or u.planner, u.arm
    )


@pytest.mark.parametrize("base", ["tuned", "paper"])
def test_zero_residual_reproduces_the_planner_over_an_episode(base):
    env = gym.make(RES_ID, scenario="random", base_planner=base)
    vmax = env.unwrapped.arm.max_tendon_speed_m_s
    obs, info = env.reset(seed=11)
    n = 0
    while True:
        u_obs = _planner_on_obs(obs, env)  # the env plans on exactly this
        np.testing.assert_allclose(obs[env.unwrapped.sim.layout["base_action"]], u_obs / vmax, atol=1e-6)
        obs, r, te, tr, info = env.step(np.zeros(3, np.float32))
        np.testing.assert_allclose(info["base_action"], u_obs / vmax, rtol=0, atol=1e-9)
        np.testing.assert_allclose(info["applied_action"], u_obs / vmax, rtol=0, atol=1e-9)
        np.testing.assert_array_equal(info["residual_action"], 0.0)
        n += 1
        if te or tr:
            break
    assert n > 50


def test_zero_residual_env_equals_plain_env_driven_by_the_planner():
    kw = dict(scenario="paper-body", base_planner="tuned", reward_mode="constrained")
    res, plain = TendonArmAvoidResidualEnv(**kw), TendonArmAvoidEnv(**kw)
    res.reset(seed=4)
    o2, _ = plain.reset(seed=4)
    vmax = plain.arm.max_tendon_speed_m_s
    direct = plain.sim.layout["prev_action"].stop
    for _t in range(plain.task.max_episode_steps):
        u = _planner_on_obs(o2, plain, res.planner)  # the direct env has no base: drive it by the residual env's
        o1, r1, _, tr1, i1 = res.step(np.zeros(3))
        o2, r2, _, tr2, i2 = plain.step(u / vmax)
        np.testing.assert_allclose(o1[:direct], o2, atol=1e-6)  # the residual obs adds the next base action
        np.testing.assert_allclose(r1, r2, atol=1e-9)
        np.testing.assert_allclose(res.sim.true_q, plain.sim.true_q, atol=1e-12)
    assert tr1 and tr2


@pytest.mark.parametrize("base", ["paper", "tuned", "tip-only"])
def test_the_residual_reaches_any_target_action_from_any_base(base):
    """Full authority: with the default residual_scale, r = (target - base) / scale lies in [-1, 1] and
    the applied action equals the target, whatever the base."""
    env = TendonArmAvoidResidualEnv(scenario="random", base_planner=base, reward_mode="constrained")
    assert env.sim.residual_scale == 2.0
    rng = np.random.default_rng(5)
    env.reset(seed=3)
    corners = 0
    for t in range(300):
        target = rng.choice([-1.0, 1.0], 3) if t % 3 == 0 else rng.uniform(-1, 1, 3)
        b = env.sim.next_base_action[0].copy()
        r = (target - b) / env.sim.residual_scale
        assert np.all(np.abs(r) <= 1.0)
        obs, _, te, tr, info = env.step(r)
        np.testing.assert_allclose(info["applied_action"], target, rtol=0, atol=1e-12)
        np.testing.assert_allclose(info["base_action"], b, rtol=0, atol=0)
        corners += bool(np.all(np.abs(target) == 1.0) and np.any(np.sign(target) != np.sign(b)))
        if te or tr:
            env.reset()
    assert corners > 20  # targets opposite to the base were reached too


def test_bad_base_planner_reward_mode_and_residual_scale_name_the_value_and_the_choices():
    with pytest.raises(ValueError, match=r"base_planner.*\['paper', 'tuned', 'tip-only'\].*'lqr'"):
        TendonArmAvoidResidualEnv(base_planner="lqr")
    with pytest.raises(ValueError, match=r"repulsion"):
        TendonArmAvoidResidualEnv(base_planner={"repulsion": 1.0})
    with pytest.raises(ValueError, match=r"reward_mode.*\['penalty', 'constrained'\].*'lagrange'"):
        TendonArmAvoidEnv(reward_mode="lagrange")
    for bad in (0, -1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match=r"residual_scale must be .*> 0, got"):
            TendonArmAvoidResidualEnv(residual_scale=bad)
    env = TendonArmAvoidResidualEnv()
    env.reset(seed=0)
    before = env.sim.obs.copy()
    with pytest.raises(ValueError):
        gym.make(RES_ID, base_planner="nope")
    np.testing.assert_array_equal(env.sim.obs, before)  # an error elsewhere changes nothing here


# ------------------------------------------------------------------------------- hidden truth
def test_observation_is_blind_to_the_hidden_truth():
    """Change the true arm, its mismatch and the true obstacles but compensate the sensor and tracker
    noise so that every reading is the same: the observations must not change."""
    env = TendonArmAvoidEnv(scenario="random", reward_mode="constrained")
    env.reset(seed=21)
    spec = env.episode
    arm = env.arm
    T = env.task.max_episode_steps
    rng = np.random.default_rng(0)
    acts = rng.uniform(-1, 1, (T, 3))

    def true_tips(q0, d, s):
        q, tips = np.array(q0), [None]
        for a in acts:
            q = np.clip(q + arm.dt_s * a * arm.max_tendon_speed_m_s, arm.tendon_min_m, arm.tendon_max_m)
            tips.append(true_position(q, 1.0, d, s))
        return np.array(tips[1:])

    q2 = np.clip(spec.q_true0 + 0.004 * np.array([1, -1, 0.5]), arm.tendon_min_m + 1e-3, arm.tendon_max_m - 1e-3)
    d2, s2 = 0.9 * spec.true_tendon_distance_m, 1.05
    shift = rng.normal(0, 0.01, spec.obstacle_pos.shape)
    spec2 = dataclasses.replace(
        spec,
        q_true0=q2,
        true_tendon_distance_m=d2,
        true_length_scale=s2,
        tip_noise=spec.tip_noise + true_tips(spec.q_true0, spec.true_tendon_distance_m, spec.true_length_scale) - true_tips(q2, d2, s2),
        obstacle_pos=spec.obstacle_pos + shift,
        obstacle_pos_noise=spec.obstacle_pos_noise - shift,
    )
    o1, i1 = env.reset(options={"episode": spec})
    env2 = TendonArmAvoidEnv(scenario="random", reward_mode="constrained")
    o2, i2 = env2.reset(options={"episode": spec2})
    np.testing.assert_array_equal(o1, o2)
    differs = 0
    for a in acts:
        o1, r1, *_ = env.step(a)
        o2, r2, *_ = env2.step(a)
        np.testing.assert_allclose(o1, o2, rtol=0, atol=1e-6)
        differs += r1 != r2
    assert differs > T // 2  # the hidden truth did change what is paid


# ------------------------------------------------------------------------------- physics through the env
def test_tendon_limits_respected():
    env = TendonArmAvoidEnv(scenario="random", reward_mode="constrained")
    env.reset(seed=2)
    for t in range(400):
        env.step(np.array([1.0, -1.0, 1.0]) if t < 200 else np.array([-1.0, 1.0, -1.0]))
        q = env.sim.true_q[0]
        assert np.all(q >= env.arm.tendon_min_m) and np.all(q <= env.arm.tendon_max_m)
    assert np.isclose(env.sim.true_q[0], env.arm.tendon_min_m).any()


def _spec_with_obstacle_on_body(env, seed=0):
    env.reset(seed=seed)
    spec = env.episode
    p = true_position(spec.q_true0, 0.5, spec.true_tendon_distance_m, spec.true_length_scale)
    pos = spec.obstacle_pos.copy()
    pos[:, 0] = p
    present = spec.obstacle_present.copy()
    present[0] = True
    rad = spec.obstacle_radius.copy()
    rad[0] = 0.005
    return dataclasses.replace(spec, obstacle_pos=pos, obstacle_present=present, obstacle_radius=rad)


@pytest.mark.parametrize("mode", ["penalty", "constrained"])
def test_collision_terminates_and_pays_the_penalty_only_in_penalty_mode(mode):
    env = TendonArmAvoidEnv(scenario="random", reward_mode=mode)
    spec = _spec_with_obstacle_on_body(env)
    env.reset(options={"episode": spec})
    obs, r, te, tr, info = env.step(np.zeros(3))
    assert info["collided"] and info["ever_collided"] and info["cost"] == 1.0 and info["clearance_m"] < 0
    assert te is (mode == "penalty") and tr is False
    if mode == "penalty":
        assert r <= -env.task.collision_penalty == -(env.task.max_episode_steps + 1) * env.task.max_step_cost
    else:
        assert -env.task.max_step_cost <= r <= 0.0


def test_info_keys_and_python_types():
    for cls, extra in ((TendonArmAvoidEnv, set()), (TendonArmAvoidResidualEnv, {"base_action", "residual_action"})):
        env = cls()
        obs, info = env.reset(seed=0)
        obs, r, te, tr, info2 = env.step(env.action_space.sample())
        keys = {
            "cost",
            "is_success",
            "clearance_m",
            "collided",
            "ever_collided",
            "tip_error_m",
            "est_tendon_error_m",
            "est_tip_error_m",
            "applied_action",  # (not "action": TorchRL's own key for the agent's action)
        } | extra
        for inf in (info, info2):
            assert set(inf) == keys
            # numpy scalars of fixed dtype (readers type info values by dtype); np.float64 is a Python float too
            for k in ("cost", "clearance_m", "tip_error_m", "est_tendon_error_m", "est_tip_error_m"):
                assert type(inf[k]) is np.float64 and isinstance(inf[k], float)
            for k in ("is_success", "collided", "ever_collided"):  # 0-d bool arrays: SyncVectorEnv stacks them as bool
                assert type(inf[k]) is np.ndarray and inf[k].shape == () and inf[k].dtype == np.bool_
            for k in {"applied_action"} | extra:
                assert inf[k].shape == (3,) and inf[k].dtype == np.float64
        assert type(r) is float and type(te) is bool and type(tr) is bool
        assert obs.dtype == np.float32 and env.observation_space.contains(obs)


def test_success_at_the_goal_without_collision():
    env = TendonArmAvoidEnv(scenario="random", max_episode_steps=5)
    env.reset(seed=0)
    spec = env.episode
    goal = true_position(spec.q_true0, 1.0, spec.true_tendon_distance_m, spec.true_length_scale)
    spec = dataclasses.replace(spec, goal=goal, obstacle_present=np.zeros_like(spec.obstacle_present))
    env.reset(options={"episode": spec})
    for _ in range(5):
        obs, r, te, tr, info = env.step(np.zeros(3))
    assert tr and info["is_success"] and info["clearance_m"] == 1.0 and info["tip_error_m"] < 1e-12


# ------------------------------------------------------------------------------- rendering
def test_record_video_with_rgb_array(tmp_path):
    pytest.importorskip("moviepy")
    pytest.importorskip("cc_rl.envs.render")
    from gymnasium.wrappers import RecordVideo

    env = gym.make(ENV_ID, render_mode="rgb_array", config={"task": {"max_episode_steps": 20}})
    frame = None
    env = RecordVideo(env, str(tmp_path / "videos"), episode_trigger=lambda e: True, disable_logger=True)
    env.reset(seed=0)
    for _ in range(20):
        _, _, te, tr, _ = env.step(env.action_space.sample())
        if te or tr:
            break
    frame = env.render()
    env.close()
    assert frame is not None and frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
    assert list((tmp_path / "videos").glob("*.mp4"))


def _make_residual_paper_tip():
    return gym.make(RES_ID, scenario="paper-tip")


def test_subproc_vec_env_steps_like_dummy_vec_env():
    """The env pickles into SB3's SubprocVecEnv workers and behaves there as in-process."""
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    sub = SubprocVecEnv([_make_residual_paper_tip] * 2, start_method="spawn")
    dummy = DummyVecEnv([_make_residual_paper_tip] * 2)
    try:
        for v in (sub, dummy):
            v.seed(21)
        o_sub, o_dummy = sub.reset(), dummy.reset()
        np.testing.assert_array_equal(o_sub, o_dummy)
        actions = np.random.default_rng(0).uniform(-1, 1, (20, 2, 3)).astype(np.float32)
        for a in actions:
            o_sub, r_sub, d_sub, _ = sub.step(a)
            o_dummy, r_dummy, d_dummy, _ = dummy.step(a)
            np.testing.assert_array_equal(o_sub, o_dummy)
            # DummyVecEnv keeps rewards in a float32 buffer, SubprocVecEnv returns the float64 values
            np.testing.assert_array_equal(r_sub.astype(np.float32), r_dummy)
            np.testing.assert_array_equal(d_sub, d_dummy)
    finally:
        sub.close()
        dummy.close()


# ------------------------------------------------------------------------------- v1: the task is learnable and fair
class _RandomPolicy:
    def __init__(self, seed):
        self.rng = np.random.default_rng(seed)

    def predict(self, obs, deterministic=True):
        return self.rng.uniform(-1, 1, (len(obs), 3)).astype(np.float32), None


def _rollout_records(scenario, policy_name, seeds, env_id=ENV_ID):
    from cc_rl.policies import ZeroPolicy, make_policy
    from cc_rl.rollout import run_episodes

    envs = [gym.make(env_id, scenario=scenario) for _ in range(len(seeds))]
    if policy_name == "random":
        pol = _RandomPolicy(seeds[0])
    elif policy_name == "zero":
        pol = ZeroPolicy(envs[0].observation_space.shape[0])
    else:
        pol = make_policy(policy_name, envs[0])
    return run_episodes(envs, pol, seeds)


def test_every_collided_episode_returns_less_than_every_collision_free_one():
    """The v1 reward: whatever the policy and the scenario, colliding never pays."""
    collided, free = [], []
    for k, scenario in enumerate(SCENARIOS):
        for j, name in enumerate(("zero", "paper", "tuned", "random")):
            recs = _rollout_records(scenario, name, [1000 * k + 10 * j + i for i in range(4)])
            collided += [r["return"] for r in recs if r["collided"]]
            free += [r["return"] for r in recs if not r["collided"]]
    assert len(collided) >= 10 and len(free) >= 10  # both kinds occur, so the comparison means something
    assert max(collided) < min(free), (max(collided), min(free))
    T, c_max = 400, TendonArmAvoidEnv().task.max_step_cost
    assert min(free) >= -T * c_max and max(collided) < -(T + 1) * c_max + 1e-9


def test_every_observation_entry_has_a_typical_magnitude_of_order_one(capsys):
    """Per-entry RMS over rollouts of the tuned planner and of random actions, every scenario, both ids
    (an obstacle slot's entries over the steps where it holds a sphere): flags aside, every entry lies
    in [0.01, 10] (printed, so a failure shows which)."""
    from cc_rl.envs.layout import obs_layout

    rows = {}
    for env_id in (ENV_ID, RES_ID):
        obs = []
        for k, scenario in enumerate(SCENARIOS):
            env = gym.make(env_id, scenario=scenario, reward_mode="constrained")
            rng = np.random.default_rng(k)
            pol = None if env_id == RES_ID else __import__("cc_rl.policies", fromlist=["make_policy"]).make_policy("tuned", env)
            for ep in range(4):
                o, _ = env.reset(seed=100 * k + ep)
                for _t in range(400):
                    obs.append(o)
                    if ep % 2:
                        a = rng.uniform(-1, 1, 3)
                    else:
                        a = np.zeros(3) if pol is None else pol.predict(o)[0]
                    o, _, te, tr, _ = env.step(a)
                    if te or tr:
                        break
        obs = np.asarray(obs, dtype=np.float64)
        lay = obs_layout(3, residual=env_id == RES_ID)
        flags = {lay["tip_reading_valid"].start} | {lay["obstacles"].start + 12 * j + 7 for j in range(3)}
        rms = np.sqrt(np.mean(obs**2, axis=0))
        o0 = lay["obstacles"].start
        for j in range(3):  # a slot's entries over the steps where that slot holds a sphere
            used = obs[:, o0 + 12 * j + 7] > 0.5
            assert used.sum() > 100
            rms[o0 + 12 * j : o0 + 12 * j + 12] = np.sqrt(np.mean(obs[used, o0 + 12 * j : o0 + 12 * j + 12] ** 2, axis=0))
        names = [(n, i - s.start) for n, s in lay.items() for i in range(s.start, s.stop)]
        for i, (name, j) in enumerate(names):
            if i not in flags:
                rows[(env_id, name, j)] = rms[i]
    with capsys.disabled():
        print("\nobservation entry RMS (min, max per block):")
        for env_id in (ENV_ID, RES_ID):
            for name in obs_layout(3, residual=env_id == RES_ID):
                v = [x for (e, n, _), x in rows.items() if e == env_id and n == name]
                if v:
                    print(f"  {env_id:32s} {name:18s} {min(v):8.3f} {max(v):8.3f}")
    bad = {k: v for k, v in rows.items() if not 0.01 <= v <= 10}
    assert not bad, bad


def _nan_at(a, idx):
    b = np.array(a, dtype=np.float64, copy=True)
    b[idx] = np.nan
    return b


@pytest.mark.parametrize(
    "change, words",
    [
        (lambda s: {"true_tendon_distance_m": 0.0}, "true_tendon_distance_m must be a finite number > 0"),
        (lambda s: {"true_length_scale": float("inf")}, "true_length_scale must be a finite number > 0"),
        (lambda s: {"true_length_scale": True}, "true_length_scale must be a finite number > 0"),
        (lambda s: {"obstacle_pos": _nan_at(s.obstacle_pos, (5, 0, 1))}, "obstacle_pos must be finite"),
        (lambda s: {"obstacle_vel": _nan_at(s.obstacle_vel, (0, 0, 0))}, "obstacle_vel must be finite"),
        (lambda s: {"obstacle_pos_noise": _nan_at(s.obstacle_pos_noise, (9, 0, 2))}, "obstacle_pos_noise must be finite"),
        (lambda s: {"tip_noise": _nan_at(s.tip_noise, (3, 1))}, "tip_noise must be finite"),
        (lambda s: {"obstacle_radius": _nan_at(s.obstacle_radius, 0)}, "obstacle_radius must be finite"),
        (lambda s: {"obstacle_radius": np.where(s.obstacle_present, 0.0, s.obstacle_radius)}, "> 0 where present"),
    ],
)
def test_a_hand_made_episode_with_a_nan_inf_or_zero_field_is_refused_and_the_env_kept(change, words):
    from cc_rl.envs.tendon_arm_avoid import TendonArmAvoidEnv

    env = TendonArmAvoidEnv(scenario="random")
    env.reset(seed=4)
    spec = env.episode
    before = env.sim.obs[0].copy()
    with pytest.raises(ValueError, match=words):
        env.reset(options={"episode": dataclasses.replace(spec, **change(spec))})
    np.testing.assert_array_equal(env.sim.obs[0], before)  # nothing was loaded


@pytest.mark.parametrize(
    "kwargs, words",
    [
        ({"dt_s": True}, "ArmConfig.dt_s must be a finite number > 0"),  # True is an int to Python
        ({"dt_s": 10.0}, "ArmConfig.dt_s must be at most 0.1"),
        ({"tendon_max_m": 1e30}, "ArmConfig.tendon_max_m must be at most 2"),
        ({"max_tendon_speed_m_s": 100.0}, "ArmConfig.max_tendon_speed_m_s must be at most 10"),
        ({"tip_noise_std_m": 1e6}, "SensorConfig.tip_noise_std_m must be at most 0.1"),
        ({"missing_reading_prob": False}, "SensorConfig.missing_reading_prob must lie in"),
    ],
)
def test_a_physically_absurd_or_boolean_config_value_is_refused_naming_the_field(kwargs, words):
    with pytest.raises(ValueError, match=words):
        gym.make(cc_rl.ENV_ID, **kwargs)


@pytest.mark.parametrize("base", [None, "mpc:horizon_steps=16:blocks=4:samples=24:iterations=2:elites=4"])
def test_the_raw_env_class_refuses_to_step_before_reset(base):
    from gymnasium.error import ResetNeeded

    from cc_rl.envs.tendon_arm_avoid import TendonArmAvoidEnv, TendonArmAvoidResidualEnv

    env = TendonArmAvoidEnv() if base is None else TendonArmAvoidResidualEnv(base_planner=base)
    with pytest.raises(ResetNeeded, match="reset"):
        env.step(np.zeros(3))
    env.reset(seed=0)
    env.step(np.zeros(3))


def test_the_estimated_clearance_of_an_observation_is_the_estimated_bodys_distance_to_the_spheres():
    """cc_rl.envs.layout.estimated_clearance_m against the estimated arc (201 points of the numpy
    kinematics at the EKF's tendon lengths) and the tracked spheres decoded from the same observation."""
    from cc_rl.envs.layout import estimated_clearance_m, obs_layout
    from cc_rl.reference import kinematics

    env = gym.make("cc_rl/TendonArmAvoid-v1", scenario="random")
    arm, k = env.unwrapped.arm, env.unwrapped.sim.max_obstacles
    obs_all = []
    for seed in range(4):
        o, _ = env.reset(seed=seed)
        for _ in range(60):
            obs_all.append(o)
            o, _, term, trunc, _ = env.step(env.action_space.sample())
            if term or trunc:
                break
    obs = np.array(obs_all)
    got = estimated_clearance_m(obs, k)
    d = decode_observation(obs, arm, k)
    xi = np.linspace(0.0, 1.0, 201)
    want = np.full(len(obs), 0.2)
    for i in range(len(obs)):
        body = kinematics.position(d["q_hat"][i], xi, arm.tendon_distance_m)
        for j in np.flatnonzero(d["obstacle_present"][i]):
            gap = np.linalg.norm(body - d["obstacle_pos"][i, j], axis=-1).min() - d["obstacle_radius"][i, j] - arm.body_radius_m
            want[i] = min(want[i], gap)
    want = np.clip(want, -0.05, 0.2)
    np.testing.assert_allclose(got, want, atol=5e-4)  # (the observation's body is a 10 mm polyline)
    assert got.min() < 0.05 and np.ptp(got) > 0.05  # near and far spheres both checked
    empty = obs[:1].copy()
    empty[:, obs_layout(k)["obstacles"]] = 0.0  # no sphere tracked
    assert estimated_clearance_m(empty, k)[0] == pytest.approx(0.2)


def test_an_unknown_keyword_is_pythons_type_error_and_our_value_error():
    """Libraries that pass an optional keyword and drop it when the env refuses it in Python's usual
    way (TorchRL's GymEnv tries frameskip=) meet the TypeError they expect; the message still names
    the valid keys, and the error is the ValueError every bad config is."""
    with pytest.raises(TypeError, match=r"unexpected keyword argument 'frameskip'") as e:
        gym.make("cc_rl/TendonArmAvoid-v1", frameskip=4)
    assert isinstance(e.value, ValueError) and "unknown config key(s) ['frameskip']" in str(e.value)
    with pytest.raises(ValueError, match=r"unknown config key\(s\) \['nope'\] in config") as e2:
        TendonArmAvoidEnv(config={"nope": 1})  # a config mapping is not a keyword: Python's phrase is not claimed
    assert "unexpected keyword argument" not in str(e2.value)
    with pytest.raises(TypeError, match="unexpected keyword argument 'frameskip'"):
        gym.make_vec("cc_rl/TendonArmAvoid-v1", num_envs=2, vectorization_mode="vector_entry_point", frameskip=4)
