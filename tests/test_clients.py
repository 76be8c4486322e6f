"""Other RL libraries on the cc_rl ids with no glue, each used as its own documentation says."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import cc_rl  # noqa: F401  (registers the ids)

torchrl = pytest.importorskip("torchrl")
ENV_ID = "cc_rl/TendonArmAvoid-v1"


@pytest.mark.slow
def test_torchrl_gymenv_builds_steps_and_reads_the_info_dict_by_id():
    import torch
    from torchrl.envs import GymEnv

    env = GymEnv(ENV_ID).auto_register_info_dict()  # (TorchRL passes frameskip=, and drops it on the TypeError)
    env.set_seed(0)
    td = env.rollout(40)
    assert td["observation"].shape == (40, 64) and td["action"].dtype == torch.float32
    nxt = td["next"]
    assert nxt["applied_action"].shape == (40, 3) and nxt["applied_action"].dtype == torch.float64  # not TorchRL's own "action"
    assert nxt["is_success"].dtype == torch.bool and nxt["clearance_m"].dtype == torch.float64
    np.testing.assert_allclose(nxt["applied_action"].numpy(), np.clip(td["action"].numpy(), -1, 1), atol=1e-6)


def test_torchrl_wraps_the_batched_env_in_same_step_autoreset_across_episode_ends():
    import torch
    from torchrl.envs import GymWrapper

    vec = gym.make_vec(
        ENV_ID,
        num_envs=3,
        vectorization_mode="vector_entry_point",
        autoreset_mode=gym.vector.AutoresetMode.SAME_STEP,
        config={"task": {"max_episode_steps": 30}},
    )
    env = GymWrapper(vec)
    assert tuple(env.batch_size) == (3,)
    env.set_seed(1)
    td = env.rollout(70, break_when_any_done=False)
    assert td.shape == (3, 70)
    done = td["next", "done"].squeeze(-1)
    assert done.sum(dim=1).min() >= 2  # every env ended and went on, twice or more
    assert td["next", "applied_action"].dtype == torch.float64
