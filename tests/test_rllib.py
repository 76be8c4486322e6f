"""RLlib trains on a cc_rl id with no glue, as its own documentation says (one short PPO iteration).

RLlib is not in the test extra: it pins gymnasium==1.2.2, so it installs only from its own lock,
`pip install -c constraints-rllib.txt -e ".[rllib,test]"`; everywhere else this module is skipped."""

from __future__ import annotations

import math

import pytest

pytest.importorskip("ray.rllib")


@pytest.mark.slow
def test_rllib_ppo_runs_an_iteration_on_the_env_id_in_its_own_env_runner():
    import ray
    from ray.rllib.algorithms.ppo import PPOConfig

    config = (
        PPOConfig()
        .environment("cc_rl:cc_rl/TendonArmAvoid-v1", env_config={"scenario": "paper-tip"})
        .env_runners(num_env_runners=1, num_envs_per_env_runner=2, rollout_fragment_length=100)
        .training(train_batch_size_per_learner=200, minibatch_size=100, num_epochs=1)
        .debugging(seed=0)
    )
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        algo = config.build_algo()
        result = algo.train()
        algo.stop()
    finally:
        ray.shutdown()
    assert result["env_runners"]["num_env_steps_sampled_lifetime"] >= 200
    assert math.isfinite(result["learners"]["default_policy"]["total_loss"])
