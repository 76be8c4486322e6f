"""cc_rl.policies: registry, obs parsing vs the planner, residual consistency, oracle privilege, seeds."""

import gymnasium as gym
import numpy as np
import pytest

import cc_rl  # noqa: F401
from cc_rl import ENV_ID, config, policies, seeds
from cc_rl.config import PlannerConfig
from cc_rl.envs.layout import decode_observation
from cc_rl.reference.planner import planner_action


@pytest.fixture(scope="module")
def env():
    e = gym.make("cc_rl/TendonArmAvoid-v1", scenario="paper-body")
    yield e
    e.close()


def test_unknown_name_lists_valid_names():
    with pytest.raises(ValueError, match="valid names") as ei:
        policies.make_policy("nope")
    for n in policies.BASELINES:
        assert n in str(ei.value)


def test_every_policy_name_is_read_by_one_parser():
    from cc_rl.policies.cbf import CBFConfig
    from cc_rl.policies.mpc import MPCConfig

    kinds = {"paper": "field", "tip-only": "field", "tuned": "field", "oracle": "oracle", "zero": "zero"}
    kinds.update({"tuned+cbf": "filter", "paper+cbf": "filter", "mpc": "mpc", "mpc-oracle": "mpc"})
    assert set(kinds) == set(policies.BASELINES)
    for name, kind in kinds.items():
        p = policies.parse_policy_name(name)
        assert (p.label, p.kind) == (name, kind) and policies.is_baseline(name)
        assert p.privileged == (name in ("oracle", "mpc-oracle"))
    assert policies.parse_policy_name("mpc").config == MPCConfig()
    p = policies.parse_policy_name("mpc-oracle:horizon_steps=8:blocks=4")
    assert (p.base, p.privileged, p.config) == ("mpc-oracle", True, MPCConfig(horizon_steps=8, blocks=4))
    p = policies.parse_policy_name("paper+cbf:barrier_rate_1_s=8")
    assert (p.kind, p.base, p.config) == ("filter", "paper", CBFConfig(barrier_rate_1_s=8.0))
    assert not policies.is_baseline("nope") and not policies.is_baseline("mpcx") and not policies.is_baseline("zero:x")
    for bad, why in (("mpc:horizon=8", "not KEY=VALUE"), ("mpc:blocks=x", "blocks must be int"), ("nope+cbf", "not a safety filter")):
        with pytest.raises(ValueError, match=why):
            policies.parse_policy_name(bad)
        with pytest.raises(ValueError, match=why):
            policies.is_baseline(bad)  # a malformed variant is an error, not an unknown name


def test_every_baseline_offers_the_one_interface(env):
    obs, _ = env.reset(seed=1)
    batch = np.stack([obs, obs])
    for name in policies.BASELINES:
        pol = policies.make_policy(name, env)
        assert isinstance(pol, policies.BaselinePolicy), name
        assert pol.privileged == policies.parse_policy_name(name).privileged and pol.obs_dim == obs.shape[0]
        one, _ = pol.predict(obs, episode_start=np.array([True]))
        assert one.shape == (3,) and one.dtype == np.float32 and np.all(np.abs(one) <= 1.0), name
        if not pol.privileged:  # (a privileged policy's batch is one row per env it controls: one here)
            two, _ = policies.make_policy(name, env).predict(batch, episode_start=np.array([True, True]))
            assert two.shape == (2, 3) and two.dtype == np.float32 and np.array_equal(two[0], one), name


def test_a_base_by_name_is_the_policy_of_that_name():
    # The residual env's bases and evaluate's baselines come from the same factories.
    from cc_rl.config import ArmConfig
    from cc_rl.envs.policy_base import check_policy_base, is_policy_base, make_base_policy

    arm = ArmConfig()
    for name in ("mpc", "mpc:horizon_steps=8:blocks=4", "tuned+cbf", "paper+cbf:barrier_rate_1_s=8"):
        assert is_policy_base(name)
        base, direct = make_base_policy(name, arm, 3), policies.make_policy(name, gym.make(ENV_ID, max_obstacles=3))
        assert type(base) is type(direct) and base.name == direct.name == name and base.config == direct.config
    for name in ("tuned", "paper", "tip-only", "zero", "nope", {"repulsion_gain": 1e-6}):
        assert not is_policy_base(name)
    for name in ("oracle", "mpc-oracle", "mpc-oracle:horizon_steps=8"):
        assert is_policy_base(name)
        with pytest.raises(ValueError, match="privileged"):
            check_policy_base(name)


def test_oracle_needs_env():
    with pytest.raises(ValueError, match="privileged"):
        policies.make_policy("oracle")


def test_paper_matches_planner_on_parsed_observation(env):
    pol = policies.make_policy("paper", env)
    obs, _ = env.reset(seed=3)
    K = env.unwrapped.sim.max_obstacles
    for _ in range(30):
        a, state = pol.predict(obs)
        assert state is None and a.shape == (3,) and a.dtype == np.float32
        assert np.all(np.abs(a) <= 1.0)
        seen = decode_observation(obs[None], env.unwrapped.arm, K)
        u = planner_action(
            seen["q_hat"][0], seen["goal"][0], seen["obstacle_pos"][0], seen["obstacle_present"][0], PlannerConfig(), env.unwrapped.arm
        )
        np.testing.assert_allclose(a, np.clip(u / env.unwrapped.arm.max_tendon_speed_m_s, -1, 1), atol=1e-6)
        obs, _, term, trunc, _ = env.step(a)
        if term or trunc:
            break


def test_batch_equals_single(env):
    pol = policies.make_policy("tip-only", env)
    obs = np.stack([env.reset(seed=s)[0] for s in range(4)])
    batch, _ = pol.predict(obs)
    assert batch.shape == (4, 3)
    for i in range(4):
        np.testing.assert_array_equal(batch[i], pol.predict(obs[i])[0])
    with pytest.raises(ValueError, match="observation must have shape"):
        pol.predict(np.zeros(7))


def test_zero_residual_reproduces_paper_policy():
    """The residual env with r = 0 applies the planner; the paper policy on the obs gives the same."""
    e = gym.make("cc_rl/TendonArmAvoidResidual-v1", scenario="paper-tip", base_planner="paper")
    pol = policies.make_policy("paper", e)
    obs, _ = e.reset(seed=5)
    for _ in range(20):
        expect, _ = pol.predict(obs)
        obs, _, term, trunc, info = e.step(np.zeros(3, dtype=np.float32))
        # the env plans on the same float32 observation the policy sees
        np.testing.assert_allclose(info["base_action"], expect, atol=1e-6)  # expect is float32
        np.testing.assert_allclose(info["applied_action"], info["base_action"], atol=1e-12)
        if term or trunc:
            break
    e.close()


def test_oracle_uses_true_state(env):
    pol = policies.make_policy("oracle", env)
    assert pol.privileged and not policies.make_policy("paper", env).privileged
    obs, _ = env.reset(seed=11)
    sim = env.unwrapped.sim
    a, _ = pol.predict(obs)
    seen = decode_observation(obs[None], env.unwrapped.arm, sim.max_obstacles)
    u = planner_action(
        sim.true_q[0], seen["goal"][0], sim.true_obstacle_pos[0], seen["obstacle_present"][0], PlannerConfig(), env.unwrapped.arm
    )
    np.testing.assert_allclose(a, np.clip(u / env.unwrapped.arm.max_tendon_speed_m_s, -1, 1), atol=1e-6)
    # differs from the estimate-based planner when the estimate is off
    assert not np.allclose(a, policies.make_policy("paper", env).predict(obs)[0])


def test_tuned_config_loads_and_is_documented():
    cfg = config.load_tuned_planner()
    assert isinstance(cfg, PlannerConfig)
    import yaml

    data = yaml.safe_load(policies.TUNED_PLANNER_PATH.read_text())
    assert "command" in data["found_by"] and "training seeds" in data["found_by"]["method"]


def test_tuned_bad_file(tmp_path):
    p = tmp_path / "t.yaml"
    p.write_text("planner: {bogus: 1}\n")
    with pytest.raises(ValueError, match="invalid"):
        config.load_tuned_planner(p)
    with pytest.raises(ValueError, match="not found"):
        config.load_tuned_planner(tmp_path / "missing.yaml")


def test_seed_ranges_disjoint():
    ev = seeds.eval_seeds(0, 1000) + seeds.eval_seeds(3, 10)
    va = seeds.validation_seeds(499, 10_000) + seeds.validation_seeds(0, 10)
    assert min(ev) >= seeds.EVAL_SEED_BASE > max(va) and min(va) >= seeds.VALID_SEED_BASE > seeds.TRAIN_SEED_LIMIT
    assert len(set(seeds.eval_seeds(0, 100_000)) & set(seeds.eval_seeds(1, 100_000))) == 0
    with pytest.raises(ValueError):
        seeds.check_train_seed(seeds.TRAIN_SEED_LIMIT)
    with pytest.raises(ValueError):
        seeds.check_train_seed(-1)


def test_candidates_seeded_and_include_table1():
    a, b = policies.sample_candidates(5, 1), policies.sample_candidates(5, 1)
    assert a == b and a[0] == PlannerConfig()
    assert policies.sample_candidates(5, 2)[1:] != a[1:]


def test_the_hidden_truth_has_one_accessor_for_every_privileged_policy():
    """cc_rl.rollout.privileged_state: the true state after reset, refused before it and for other envs;
    an env of another kind can offer its own ``privileged_state()``."""
    from cc_rl import rollout

    env = gym.make(ENV_ID, scenario="paper-body")
    with pytest.raises(ValueError, match="only after reset"):
        rollout.privileged_state(env)
    env.reset(seed=3)
    st = rollout.privileged_state(env)
    sim = env.unwrapped.sim
    np.testing.assert_array_equal(st["q_true"], sim.true_q[0])
    np.testing.assert_array_equal(st["obstacle_pos"], sim.true_obstacle_pos[0])
    assert st["step"] == 0 and st["obstacle_path"].shape[1:] == st["obstacle_pos"].shape
    present = env.unwrapped.episode.obstacle_present
    np.testing.assert_array_equal(st["obstacle_path"][0][present], st["obstacle_pos"][present])  # the path starts where they are
    with pytest.raises(ValueError, match="privileged"):
        rollout.check_privileged_env(gym.make("CartPole-v1"), "policy 'oracle'")

    from gymnasium.envs.classic_control import CartPoleEnv

    class OwnTruth(CartPoleEnv):
        def privileged_state(self):
            return {"q_true": np.full(3, 0.1), "obstacle_pos": np.zeros((1, 3))}

    mine = gym.wrappers.TimeLimit(OwnTruth(), 10)
    rollout.check_privileged_env(mine, "policy 'oracle'")
    assert rollout.privileged_state(mine)["q_true"].tolist() == [0.1, 0.1, 0.1]
