"""cc_rl: an open Gymnasium benchmark for safe control of a tendon-driven continuum arm.

Importing ``cc_rl`` only registers the environment ids (string entry points; numba compiles lazily
at the first env creation):

* ``cc_rl/TendonArmAvoid-v1`` -> :class:`cc_rl.envs.tendon_arm_avoid.TendonArmAvoidEnv`
* ``cc_rl/TendonArmAvoidResidual-v1`` -> :class:`cc_rl.envs.tendon_arm_avoid.TendonArmAvoidResidualEnv`
* ``cc_rl/TendonArmAvoidGoal-v1``, ``cc_rl/TendonArmAvoidGoalResidual-v1`` -> their goal-conditioned
  variants for HER, :mod:`cc_rl.envs.goal`
* ``cc_rl/MultiSegmentArmAvoid-v1``, ``cc_rl/MultiSegmentArmAvoidResidual-v1`` -> the arm of 2 or 3
  segments with a tracker per segment (``segments=``), :mod:`cc_rl.envs.multi_segment_arm`

``gymnasium.make("cc_rl:cc_rl/TendonArmAvoid-v1", scenario="random")`` works from a fresh process.
The envs truncate themselves at ``task.max_episode_steps`` (configurable), so the registry sets no
``max_episode_steps`` and gymnasium adds no second TimeLimit.

Vector hook: when ``cc_rl/envs/vector.py`` exists, the ids also get the ``vector_entry_point``
named in :data:`VECTOR_ENTRY_POINTS` (used by ``gymnasium.make_vec``); otherwise gymnasium falls back
to its own sync/async vectorisation.
"""

from __future__ import annotations

__version__ = "2.3.0"

#: The registered ids, defined here once: the direct task and its residual variant.
ENV_ID = "cc_rl/TendonArmAvoid-v1"
RESIDUAL_ENV_ID = "cc_rl/TendonArmAvoidResidual-v1"

ENTRY_POINTS = {
    ENV_ID: "cc_rl.envs.tendon_arm_avoid:TendonArmAvoidEnv",
    RESIDUAL_ENV_ID: "cc_rl.envs.tendon_arm_avoid:TendonArmAvoidResidualEnv",
}
#: The goal-conditioned variants for HER (Dict observations; cc_rl/envs/goal.py), without a batched env.
GOAL_ENV_ID = "cc_rl/TendonArmAvoidGoal-v1"
GOAL_RESIDUAL_ENV_ID = "cc_rl/TendonArmAvoidGoalResidual-v1"
GOAL_ENTRY_POINTS = {
    GOAL_ENV_ID: "cc_rl.envs.goal:TendonArmAvoidGoalEnv",
    GOAL_RESIDUAL_ENV_ID: "cc_rl.envs.goal:TendonArmAvoidGoalResidualEnv",
}
#: The arm of 2 or 3 segments (numpy; cc_rl/envs/multi_segment_arm.py; batched in
#: cc_rl/envs/multi_segment_vector.py). An id of
#: its own rather than ``segments=`` on the ids above: those are the one-segment task whose spaces,
#: batched env and published results keep their meaning; ``segments=1`` here is refused with a pointer to them.
MULTI_SEGMENT_ENV_ID = "cc_rl/MultiSegmentArmAvoid-v1"
MULTI_SEGMENT_RESIDUAL_ENV_ID = "cc_rl/MultiSegmentArmAvoidResidual-v1"
MULTI_SEGMENT_ENTRY_POINTS = {
    MULTI_SEGMENT_ENV_ID: "cc_rl.envs.multi_segment_arm:MultiSegmentArmAvoidEnv",
    MULTI_SEGMENT_RESIDUAL_ENV_ID: "cc_rl.envs.multi_segment_arm:MultiSegmentArmAvoidResidualEnv",
}
#: Entry points of the batched VectorEnvs (``gymnasium.make_vec``): cc_rl/envs/vector.py for one
#: segment, cc_rl/envs/multi_segment_vector.py for several.
VECTOR_ENTRY_POINTS = {
    ENV_ID: "cc_rl.envs.vector:TendonArmAvoidVectorEnv",
    RESIDUAL_ENV_ID: "cc_rl.envs.vector:TendonArmAvoidResidualVectorEnv",
    MULTI_SEGMENT_ENV_ID: "cc_rl.envs.multi_segment_vector:MultiSegmentArmAvoidVectorEnv",
    MULTI_SEGMENT_RESIDUAL_ENV_ID: "cc_rl.envs.multi_segment_vector:MultiSegmentArmAvoidResidualVectorEnv",
}


def _register() -> None:
    from gymnasium.envs.registration import register, registry

    for env_id, entry in ENTRY_POINTS.items():
        if env_id in registry:
            continue
        register(
            id=env_id,
            entry_point=entry,
            vector_entry_point=VECTOR_ENTRY_POINTS[env_id],
            max_episode_steps=None,  # the env truncates itself (task.max_episode_steps)
        )
    for env_id, entry in MULTI_SEGMENT_ENTRY_POINTS.items():
        if env_id not in registry:
            register(id=env_id, entry_point=entry, vector_entry_point=VECTOR_ENTRY_POINTS[env_id], max_episode_steps=None)
    for env_id, entry in GOAL_ENTRY_POINTS.items():
        if env_id not in registry:
            register(id=env_id, entry_point=entry, max_episode_steps=None)


_register()

from cc_rl import _moved  # noqa: E402 (after the ids: the old module paths, cc_rl.mpc -> cc_rl.policies.mpc, ...)

_moved.install()
