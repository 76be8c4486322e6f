"""Scenarios: YAML (``configs/scenarios/<name>.yaml``) -> validated :class:`Scenario` -> :func:`sample_episode`.

=============  =======================================================================================
scenario       what it tests
=============  =======================================================================================
paper-tip      the paper's Fig. 6: fixed start/goal (mm jitter), one 5 mm sphere at 0.04 m/s crossing
               near the tip's height next to the goal; random initial EKF estimate, obstacle starts far
paper-body     the paper's Fig. 7 (main claim): as paper-tip but crossing near mid-body, so the body,
               not only the tip, must evade
random         random start and reachable goal, 1-3 spheres (3-8 mm) at 0.02-0.08 m/s crossing near the
               body along the start->goal motion (some bouncing in a box)
transient      the filter starts several mm per tendon off while a sphere is already near the body:
               avoidance before the EKF has converged
mismatch       true arm's d and length scale off by up to 10 %, 8 mm sensor noise, 10 % missing
               readings, noisy obstacle tracker
=============  =======================================================================================

Geometry of a crossing (all scenarios): a reference configuration ``q_ref = (1 - lam) q_start + lam
q_goal`` and a backbone point ``r = p_true(q_ref, xi)``; the sphere moves on a straight line with
random azimuth (and optional elevation) whose closest approach to ``r`` is ``offset`` (perpendicular,
horizontal), reached at ``crossing_time``. The offset keeps crossings avoidable (the mid-body only
moves ~2 cm sideways) while an arm that ignores the obstacle collides or comes close.

Every episode is re-drawn (bounded, deterministic under the rng) until: the initial true body's
clearance to each obstacle lies in ``obstacles.initial_clearance_m``; no obstacle comes within
``radius + body_radius + avoid_margin_m`` of the base column (origin to ``z = base_keepout_m``); and
:func:`is_avoidable` holds. ``max_retries`` (default 200, at most :data:`MAX_RETRIES_LIMIT` = 10,000)
bounds the draws per episode; past it the sampler raises ``RuntimeError`` with the count of each
rejection reason, and a sampler that has drawn for more than 2 s prints its progress on the way.

Precedence of sensor settings
-----------------------------
``SensorConfig`` defaults < the scenario YAML ``sensor:`` block < explicit env kwargs. Build the
sensor with :func:`resolve_sensor` (``resolve_sensor(scenario, {"tip_noise_std_m": 0.002})``) and
pass it to :func:`sample_episode`, which uses it verbatim (``sensor=None`` -> the scenario's).
Model mismatch (true ``d``, length scale) comes from the scenario only; change it with
:meth:`Scenario.with_overrides`.

Sampling many episodes of one scenario: ``EpisodeSampler(scenario, arm, sensor, T, K).sample(rng)`` is
:func:`sample_episode` (the same episode, the same generator state afterwards) without its per-call
set-up; the envs use it.

Files: :mod:`~cc_rl.scenarios.schema` (the YAML schema, :class:`EpisodeSpec`),
:mod:`~cc_rl.scenarios.reference` (the plain numpy sampler, the definition),
:mod:`~cc_rl.scenarios.compiled` (the same as one numba kernel, with guarded decisions) and
:mod:`~cc_rl.scenarios.sampler` (:class:`EpisodeSampler`, :func:`sample_episode`,
``python -m cc_rl.scenarios``). Everything public is importable from ``cc_rl.scenarios``.

True (mismatched) kinematics: the true backbone point is ``kinematics.position(scale * q, xi,
d_true)`` -- same curvature and bending plane as the nominal model with ``d_true``, arc length
``scale * mean(q)`` (see :func:`true_position`).
"""

from __future__ import annotations

from cc_rl._nb.kinematics import position_exact, true_points
from cc_rl.scenarios import compiled, sampler  # noqa: F401 (the submodules, where their tunables are patched)
from cc_rl.scenarios.compiled import GUARD_M, sample_nb  # noqa: F401 (the guard; the kernel BatchSim loads through)
from cc_rl.scenarios.reference import (
    certificate_reference,
    move_and_hold,
    reference_sample,
    reject_reason,
    sample_once,
    true_position,
)
from cc_rl.scenarios.sampler import (
    EpisodeSampler,
    avoidance_certificate,
    is_avoidable,
    motor_limit_effect,
    sample_episode,
    sample_episode_with_stats,
)
from cc_rl.scenarios.schema import (
    MAX_RETRIES_LIMIT,
    N_AVOID_POINTS,
    N_BODY_POINTS,
    PARKED_POSITION_M,
    SCENARIO_DIR,
    SCENARIOS,
    EpisodeSpec,
    EstimateSpec,
    GoalSpec,
    MismatchSpec,
    ObstacleSpec,
    Scenario,
    StartSpec,
    load_scenario,
    resolve_sensor,
)

__all__ = [
    "SCENARIOS",
    "SCENARIO_DIR",
    "Scenario",
    "StartSpec",
    "GoalSpec",
    "EstimateSpec",
    "ObstacleSpec",
    "MismatchSpec",
    "EpisodeSpec",
    "EpisodeSampler",
    "load_scenario",
    "resolve_sensor",
    "sample_episode",
    "sample_episode_with_stats",
    "avoidance_certificate",
    "is_avoidable",
    "true_position",
    "move_and_hold",
    "motor_limit_effect",
    "MAX_RETRIES_LIMIT",
    "N_BODY_POINTS",
    "N_AVOID_POINTS",
    "PARKED_POSITION_M",
]

# The old private names (tests and old callers): the reference's and the kernels' pieces ...
_sample_once, _reject_reason, _certificate_reference, _reference_sample = (
    sample_once,
    reject_reason,
    certificate_reference,
    reference_sample,
)
_true_points_nb, _position_exact_nb, _GUARD_M = true_points, position_exact, GUARD_M
# The tunables live in their one home (patch them there): compiled.GUARD_M, sampler._RETRY_CHUNK, sampler._PROGRESS_AFTER_S.
