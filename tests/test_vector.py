"""cc_rl.envs.vector: the batched VectorEnv equals N single envs; autoreset; make_vec; bench smoke."""

from __future__ import annotations

import pickle

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode, SyncVectorEnv

import cc_rl  # noqa: F401  (registers the ids)
from cc_rl.config import EKFConfig
from cc_rl.envs import threads
from cc_rl.envs.vector import TendonArmAvoidResidualVectorEnv, TendonArmAvoidVectorEnv
from cc_rl.reference.estimation import PaperEKF
from cc_rl.scenarios import true_position

ENV_ID = "cc_rl/TendonArmAvoid-v1"
RES_ID = "cc_rl/TendonArmAvoidResidual-v1"
TOL = 1e-9


def _singles(env_id, n, mode, **kw):
    return SyncVectorEnv([lambda: gym.make(env_id, **kw) for _ in range(n)], autoreset_mode=mode)


def _assert_infos_equal(a, b, where):
    assert set(a) == set(b), (where, sorted(set(a) ^ set(b)))
    for k in a:
        if k in ("final_obs",):
            for x, y in zip(a[k], b[k]):
                assert (x is None) == (y is None), where
                if x is not None:
                    np.testing.assert_allclose(x, y, rtol=0, atol=TOL, err_msg=f"{where} {k}")
        elif isinstance(a[k], dict):
            _assert_infos_equal(a[k], b[k], f"{where}/{k}")
        else:
            assert np.asarray(a[k]).dtype == np.asarray(b[k]).dtype, (where, k, a[k].dtype, b[k].dtype)
            if a[k].dtype == bool:
                np.testing.assert_array_equal(a[k], b[k], err_msg=f"{where} {k}")
            else:
                np.testing.assert_allclose(a[k], b[k], rtol=0, atol=TOL, err_msg=f"{where} {k}")


def _compare(env_id, n, steps, mode, seed, scale=1.5, **kw):
    ref = _singles(env_id, n, mode, **kw)
    vec = gym.make_vec(env_id, num_envs=n, autoreset_mode=mode, **kw)
    assert isinstance(vec.unwrapped, TendonArmAvoidVectorEnv)
    rng = np.random.default_rng(seed)
    o1, i1 = ref.reset(seed=seed)
    o2, i2 = vec.reset(seed=seed)
    np.testing.assert_allclose(o1, o2, rtol=0, atol=TOL)
    _assert_infos_equal(i1, i2, "reset")
    n_term = n_trunc = 0
    for t in range(steps):
        a = rng.uniform(-scale, scale, (n, 3)).astype(np.float32)
        r1 = ref.step(a)
        r2 = vec.step(a)
        for k, name in enumerate(("obs", "reward", "terminated", "truncated")):
            assert r1[k].shape == r2[k].shape, (t, name)
            np.testing.assert_allclose(r1[k], r2[k], rtol=0, atol=TOL, err_msg=f"step {t} {name}")
        _assert_infos_equal(r1[4], r2[4], f"step {t}")
        n_term += int(np.sum(r1[2]))
        n_trunc += int(np.sum(r1[3]))
    ref.close()
    vec.close()
    return n_term, n_trunc


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
@pytest.mark.parametrize("env_id", [ENV_ID, RES_ID])
def test_batched_equals_single_envs_over_episodes_and_autoresets(env_id, mode):
    # short episodes: truncations AND collisions (terminations) at different steps in different envs
    n_term, n_trunc = _compare(env_id, 5, 300, mode, seed=1, scenario="random", config={"task": {"max_episode_steps": 100}}, scale=1.0)
    assert n_term >= 1 and n_trunc >= 5  # autoresets after both kinds of episode end


@pytest.mark.parametrize("env_id", [ENV_ID, RES_ID])
def test_autoreset_disabled_is_gymnasiums_ended_envs_wait_for_a_masked_reset(env_id):
    """AutoresetMode.DISABLED against SyncVectorEnv's: ended envs stay ended; the user resets them with
    reset_mask and the episodes go on as N single envs' do; a step before that is refused, changing nothing."""
    n, kw = 4, dict(scenario="random", config={"task": {"max_episode_steps": 60}})
    ref = _singles(env_id, n, AutoresetMode.DISABLED, **kw)
    vec = gym.make_vec(env_id, num_envs=n, autoreset_mode="Disabled", **kw)
    assert vec.metadata["autoreset_mode"] is AutoresetMode.DISABLED
    o1, _ = ref.reset(seed=3)
    o2, _ = vec.reset(seed=3)
    rng, resets = np.random.default_rng(0), 0
    for t in range(200):
        a = rng.uniform(-1, 1, (n, 3)).astype(np.float32)
        r1, r2 = ref.step(a), vec.step(a)
        for k, name in enumerate(("obs", "reward", "terminated", "truncated")):
            np.testing.assert_allclose(r1[k], r2[k], rtol=0, atol=TOL, err_msg=f"step {t} {name}")
        _assert_infos_equal(r1[4], r2[4], f"step {t}")
        done = r1[2] | r1[3]
        if done.any():
            if resets == 0:  # once: stepping an ended env is refused and leaves every env as it was
                before = vec.unwrapped.sim.obs.copy()
                with pytest.raises(gym.error.ResetNeeded, match=r"ended and autoreset_mode is DISABLED"):
                    vec.step(a)
                np.testing.assert_array_equal(vec.unwrapped.sim.obs, before)
            o1, i1 = ref.reset(options={"reset_mask": done})
            o2, i2 = vec.reset(options={"reset_mask": done})
            np.testing.assert_allclose(o1, o2, rtol=0, atol=TOL, err_msg=f"reset after step {t}")
            for k in ("clearance_m", "tip_error_m", "applied_action"):  # the reset envs' infos
                np.testing.assert_allclose(np.asarray(i1[k])[done], np.asarray(i2[k])[done], rtol=0, atol=TOL)
            resets += int(done.sum())
    assert resets >= 2 * n  # episodes ended and were reset in every env, more than once
    ref.close()
    vec.close()


@pytest.mark.parametrize("scenario", ["transient", "mismatch"])
def test_batched_equals_single_envs_collisions_and_mismatch(scenario):
    n_term, n_trunc = _compare(
        ENV_ID, 4, 90, AutoresetMode.NEXT_STEP, seed=3, scenario=scenario, config={"task": {"max_episode_steps": 30}}, scale=3.0
    )
    assert n_term + n_trunc >= 8


def test_make_vec_returns_batched_env_with_spaces_and_mode():
    vec = gym.make_vec(ENV_ID, num_envs=7)
    assert type(vec) is TendonArmAvoidVectorEnv
    assert vec.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    single = gym.make(ENV_ID)
    assert vec.single_observation_space == single.observation_space
    assert vec.single_action_space == single.action_space
    assert vec.observation_space.shape == (7, single.observation_space.shape[0])
    assert vec.action_space.shape == (7, 3)
    res = gym.make_vec(RES_ID, num_envs=2, autoreset_mode="SameStep")
    assert type(res) is TendonArmAvoidResidualVectorEnv and res.metadata["autoreset_mode"] == AutoresetMode.SAME_STEP
    obs, info = vec.reset(seed=0)
    assert vec.observation_space.contains(obs) and "_cost" in info and info["applied_action"].shape == (7, 3)


def test_next_step_autoreset_semantics():
    vec = TendonArmAvoidVectorEnv(num_envs=3, max_episode_steps=5)
    obs, _ = vec.reset(seed=0)
    for _t in range(5):
        obs, rew, term, trunc, info = vec.step(np.zeros((3, 3)))
    assert trunc.all() and not term.any()
    last = obs.copy()
    # the next step ignores the actions (even NaN) of ended envs, resets them: reward 0, flags False
    obs, rew, term, trunc, info = vec.step(np.full((3, 3), np.nan))
    assert not (term.any() or trunc.any()) and np.all(rew == 0.0)
    assert np.all(vec.sim.step_count == 0) and not np.array_equal(obs, last)
    np.testing.assert_array_equal(info["applied_action"], 0.0)
    obs, rew, term, trunc, info = vec.step(np.zeros((3, 3)))
    assert np.all(vec.sim.step_count == 1) and np.all(rew < 0)
    with pytest.raises(ValueError):
        vec.step(np.full((3, 3), np.nan))  # not ended: non-finite actions are refused


def test_same_step_autoreset_semantics():
    vec = TendonArmAvoidVectorEnv(num_envs=2, max_episode_steps=4, autoreset_mode=AutoresetMode.SAME_STEP)
    vec.reset(seed=1)
    for _t in range(3):
        vec.step(np.zeros((2, 3)))
    before = vec.sim.obs.copy()
    obs, rew, term, trunc, info = vec.step(np.zeros((2, 3)))
    assert trunc.all()
    assert info["_final_obs"].all() and info["_final_info"].all()
    assert np.all(vec.sim.step_count == 0)  # already reset: obs is the new episode's first obs
    np.testing.assert_array_equal(obs, vec.sim.obs)
    assert not np.array_equal(info["final_obs"][0], before[0])  # the last obs of the old episode
    assert info["final_info"]["applied_action"].shape == (2, 3)


def test_seeding_conventions_and_reset_mask():
    a = TendonArmAvoidVectorEnv(num_envs=3)
    b = TendonArmAvoidVectorEnv(num_envs=3)
    oa, _ = a.reset(seed=5)
    ob, _ = b.reset(seed=[5, 6, 7])
    np.testing.assert_array_equal(oa, ob)
    single = gym.make(ENV_ID)
    o1, _ = single.reset(seed=6)
    np.testing.assert_array_equal(oa[1], o1)
    a.step(np.zeros((3, 3)))
    keep = a.sim.obs[[0, 2]].copy()
    obs, _ = a.reset(options={"reset_mask": np.array([False, True, False])})
    np.testing.assert_array_equal(obs[[0, 2]], keep)
    o2, _ = single.reset()  # the second episode of env seed 6
    np.testing.assert_array_equal(obs[1], o2)
    with pytest.raises(ValueError):
        a.reset(seed=[1, 2])
    with pytest.raises(ValueError):
        a.reset(options={"bogus": 1})


def test_batched_ekf_equals_filterpy_reference():
    vec = TendonArmAvoidVectorEnv(num_envs=3, scenario="mismatch", reward_mode="constrained", max_episode_steps=150)
    vec.reset(seed=2)
    specs = list(vec.episodes)
    refs = [PaperEKF(s.q_hat0, EKFConfig(), vec.arm.dt_s, vec.arm.tendon_distance_m) for s in specs]
    rng = np.random.default_rng(0)
    for t in range(1, 151):
        vec.step(rng.uniform(-1, 1, (3, 3)))
        for i, (s, ref) in enumerate(zip(specs, refs)):
            ref.predict(vec.sim.action[i] * vec.arm.max_tendon_speed_m_s)
            if s.reading_missing[t - 1]:
                ref.update(None)
            else:
                ref.update(true_position(vec.sim.true_q[i], 1.0, s.true_tendon_distance_m, s.true_length_scale) + s.tip_noise[t - 1])
            np.testing.assert_allclose(vec.sim.q_hat[i], ref.x, rtol=0, atol=1e-9)
            np.testing.assert_allclose(vec.sim.P[i], ref.P, rtol=1e-9, atol=1e-15)


def test_the_kernels_typed_list_of_generators_follows_every_reseed_and_unpickling(monkeypatch):
    monkeypatch.setattr(threads, "AUTO_PARALLEL_MIN_ENVS", 3)  # the list is kept from this many envs on
    small = TendonArmAvoidVectorEnv(num_envs=2)
    small.reset(seed=5)
    assert small._rng_list is None  # fewer envs: the Generators themselves (no compilation)
    vec = TendonArmAvoidVectorEnv(num_envs=3)
    vec.reset(seed=5)
    same = lambda v: all(v._rng_list[i] is v._rngs[i] for i in range(v.num_envs))  # noqa: E731
    assert same(vec)
    old = vec._rngs[1]
    vec.reset(seed=[None, 9, None], options={"reset_mask": np.array([False, True, False])})
    assert vec._rngs[1] is not old and same(vec)
    vec2 = pickle.loads(pickle.dumps(vec))
    assert same(vec2)
    a = np.full((3, 3), 0.3)
    for _ in range(3):  # autoresets drawn through the list give the copy the same episodes
        np.testing.assert_array_equal(vec.step(a)[0], vec2.step(a)[0])


def test_bad_arguments_and_pickle():
    with pytest.raises(ValueError):
        TendonArmAvoidVectorEnv(num_envs=0)
    with pytest.raises(ValueError, match="autoreset_mode must be an AutoresetMode"):
        TendonArmAvoidVectorEnv(num_envs=2, autoreset_mode="Sometimes")
    with pytest.raises(ValueError, match="unknown config"):
        TendonArmAvoidVectorEnv(num_envs=2, bogus_key=1)
    vec = TendonArmAvoidVectorEnv(num_envs=2)
    vec.reset(seed=0)
    with pytest.raises(ValueError):
        vec.step(np.zeros((3, 3)))
    vec2 = pickle.loads(pickle.dumps(vec))
    a = np.full((2, 3), 0.3)
    np.testing.assert_array_equal(vec.step(a)[0], vec2.step(a)[0])


def test_render_rgb_array_one_frame_per_env():
    pytest.importorskip("matplotlib")
    vec = TendonArmAvoidVectorEnv(num_envs=2, render_mode="rgb_array")
    vec.reset(seed=0)
    frames = vec.render()
    assert len(frames) == 2 and frames[0].ndim == 3 and frames[0].dtype == np.uint8
    vec.close()


def test_bench_quick_runs(capsys):
    bench = pytest.importorskip("cc_rl.experiments.bench")
    bench.main(["--quick", "--tiny"])
    out = capsys.readouterr().out
    assert "batched" in out and ("PASS" in out or "MISS" in out)
    import re

    for name in ("mpc", "mpc-oracle"):  # the search time of the planners with a horizon, and their compute per step
        pattern = rf"{name} +search: median +\d+\.\d+ ms, 95th percentile +\d+\.\d+ ms; per step +\d+\.\d+ ms"
        assert re.search(pattern, out), out[-800:]
    # time per decision of every kind of policy, the network's against the MPC's measured in the same run
    for name in ("tuned", "tuned-python", "mpc-oracle", "network", "network-torch", "lstm-torch"):
        pattern = (
            rf"{name} +CPU mean +\d+\.\d+ us, median +\d+\.\d+ us; wall median +\d+\.\d+ us; +\d+ decisions \(teacher "
            rf"labels\) per CPU-s +mpc / this +\d+\.\dx"
        )
        assert re.search(pattern, out), (name, out[-1200:])
    assert re.search(r"(PASS|MISS)  network decision <= 1/50 of the mpc's \(mean CPU\): \d+\.\dx", out)
    # the two-segment arm beside the one-segment arm in the same loop, per tendon, and its target
    for what in ("2 segments, single env", "2 segments, N=256", "1 segment, N=256", "2 segments, SB3, N=256", "1 segment, SB3, N=256"):
        assert re.search(rf"{what} +\d+\.\d+ us CPU per env-step \( *\d+\.\d+ wall\), +\d+\.\d+ us CPU per tendon", out), what
    assert re.search(r"(PASS|MISS)  two segments batched at the one-segment speed per tendon \(N=256, CPU, resets included\): ", out)


@pytest.mark.parametrize("env_id", [ENV_ID, RES_ID])
def test_parallel_kernel_is_bit_identical_to_serial(env_id):
    kw = dict(scenario="random", config={"task": {"max_episode_steps": 50}})
    cls = TendonArmAvoidVectorEnv if env_id == ENV_ID else TendonArmAvoidResidualVectorEnv
    ser, par = cls(num_envs=37, parallel=False, **kw), cls(num_envs=37, parallel=True, **kw)
    ser.reset(seed=4)
    par.reset(seed=4)
    rng = np.random.default_rng(1)
    for _t in range(120):
        a = rng.uniform(-1.2, 1.2, (37, 3))
        r1, r2 = ser.step(a), par.step(a)
        for x, y in zip(r1[:4], r2[:4]):
            np.testing.assert_array_equal(x, y)
        for k, v in ser.sim.buffers().items():  # the whole state, not only what the step returns
            np.testing.assert_array_equal(v, par.sim.buffers()[k], err_msg=k)
    with pytest.raises(ValueError):
        par.step(np.full((37, 3), np.inf))


def test_undecided_draws_fall_back_to_the_reference_inside_the_vector_env(monkeypatch):
    # With a huge guard every compiled decision is undecided: each reset restores the env's generator
    # and redraws with the reference code. The episodes must be the same as without the fallback.
    from cc_rl import scenarios

    kw = dict(scenario="transient", config={"task": {"max_episode_steps": 30}})
    a = TendonArmAvoidVectorEnv(num_envs=3, **kw)
    a.reset(seed=9)
    acts = np.random.default_rng(0).uniform(-1, 1, (70, 3, 3))
    ref = [a.step(x)[0] for x in acts]
    monkeypatch.setattr(scenarios.compiled, "GUARD_M", 0.05)
    b = TendonArmAvoidVectorEnv(num_envs=3, **kw)
    b.reset(seed=9)
    for x, o in zip(acts, ref):
        np.testing.assert_array_equal(b.step(x)[0], o)
    assert all(not isinstance(src, tuple) for src in b._episode_src)  # reference specs, kept as specs


def test_episodes_are_redrawn_exactly_on_access():
    vec = TendonArmAvoidVectorEnv(num_envs=2, scenario="random", config={"task": {"max_episode_steps": 40}})
    vec.reset(seed=5)
    single = gym.make(ENV_ID, scenario="random", config={"task": {"max_episode_steps": 40}}).unwrapped
    single.reset(seed=6)
    spec = vec.episodes[1]
    for f in ("q_true0", "q_hat0", "goal", "obstacle_pos", "tip_noise", "obstacle_vel_noise"):
        np.testing.assert_array_equal(getattr(spec, f), getattr(single.episode, f))
    assert vec.episodes[1] is spec  # rebuilt once, then kept


@pytest.mark.skipif(not hasattr(__import__("os"), "fork"), reason="needs os.fork")
def test_threaded_env_still_steps_in_a_forked_child():
    # The thread pool does not survive fork; a child must build its own instead of waiting forever.
    import multiprocessing as mp

    kw = dict(scenario="random", config={"task": {"max_episode_steps": 20}}, parallel=True)
    TendonArmAvoidVectorEnv(num_envs=8, **kw).reset(seed=0)  # the parent's pool exists now
    ctx = mp.get_context("fork")
    with ctx.Pool(1) as pool:
        res = pool.apply_async(_child_steps, (kw,))
        total = res.get(timeout=120)
    assert np.isfinite(total)


def _child_steps(kw):
    vec = TendonArmAvoidVectorEnv(num_envs=8, **kw)
    vec.reset(seed=1)
    total = 0.0
    for _ in range(45):  # through resets
        total += float(vec.step(np.zeros((8, 3)))[1].sum())
    return total


def test_step_before_reset_is_refused_like_the_single_env():
    from gymnasium.error import ResetNeeded

    vec = TendonArmAvoidVectorEnv(num_envs=3, scenario="random")
    with pytest.raises(ResetNeeded, match=r"\[0, 1, 2\] were never reset"):
        vec.step(np.zeros((3, 3)))
    vec.reset(seed=0, options={"reset_mask": np.array([True, False, True])})
    with pytest.raises(ResetNeeded, match=r"\[1\] were never reset"):
        vec.step(np.zeros((3, 3)))
    vec.reset(seed=0)
    vec.step(np.zeros((3, 3)))  # now it steps


def test_odd_inputs_are_value_errors_that_name_the_problem_and_change_nothing():
    import gymnasium as gym

    from cc_rl.experiments.sb3_vec_env import make_sb3_vec_env

    env = gym.make(cc_rl.ENV_ID, scenario="random").unwrapped  # no passive checker in between
    obs0, _ = env.reset(seed=0)
    for options, needle in (
        ({"episode": 3}, r"options\['episode'\] must be an EpisodeSpec .* got int 3"),
        ({"episodes": None}, r"unknown reset option\(s\) \['episodes'\]; valid: \['episode'\]"),
        ("all", "options must be a dict or None, got str"),
    ):
        with pytest.raises(ValueError, match=needle):
            env.reset(seed=1, options=options)
    for action in ({"a": 1}, "up", [[0.1, 0.0], [0.0]]):
        with pytest.raises(ValueError, match="action must be 3 real numbers"):
            env.step(action)
    np.testing.assert_array_equal(env.sim.obs[0], obs0)  # nothing was reset or stepped

    vec = TendonArmAvoidVectorEnv(num_envs=2, scenario="random")
    obs0, _ = vec.reset(seed=0)
    for options, needle in (
        ({"episodes": 3}, r"options\['episodes'\] must be a list of 2 EpisodeSpec"),
        ({"episodes": [3, None]}, r"options\['episodes'\] must be a list of 2 EpisodeSpec"),
    ):
        with pytest.raises(ValueError, match=needle):
            vec.reset(seed=1, options=options)
    with pytest.raises(ValueError, match=r"actions must be a \(2, 3\) array of real numbers"):
        vec.step({"a": 1})
    np.testing.assert_array_equal(vec.sim.obs, obs0)

    sb3 = make_sb3_vec_env(cc_rl.RESIDUAL_ENV_ID, n_envs=2)
    sb3.reset()
    with pytest.raises(ValueError, match=r"actions must be a \(2, 3\) array of real numbers"):
        sb3.step({"a": 1})


@pytest.mark.parametrize(
    "bad",
    [
        np.array(["0.1", "0", "0"]),
        np.array([True, False, True]),
        np.array([0.1 + 1j, 0, 0]),
        np.array(["2020-01-01"] * 3, dtype="datetime64[D]"),
        np.array([0.1, None, 0.0], dtype=object),
        ["1", "2", "3"],
    ],
)
def test_an_action_that_is_not_real_numbers_is_refused_in_every_interface(bad):
    """Issue: numpy turned '1' and True into 1.0, a datetime into an integer, and dropped imaginary parts."""
    import gymnasium as gym

    from cc_rl.experiments.sb3_vec_env import make_sb3_vec_env

    env = gym.make(cc_rl.ENV_ID)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action must be 3 real numbers"):
        env.step(bad)
    vec = TendonArmAvoidVectorEnv(num_envs=2, scenario="random")
    vec.reset(seed=0)
    sb3 = make_sb3_vec_env(cc_rl.ENV_ID, n_envs=2)
    sb3.reset()
    batch = np.stack([np.asarray(bad)] * 2)
    for target in (vec.step, sb3.step):
        with pytest.raises(ValueError, match=r"actions must be a \(2, 3\) array of real numbers"):
            target(batch)
