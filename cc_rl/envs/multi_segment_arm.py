"""Safe control of a continuum arm of S tendon-driven segments among moving spheres, with a position
tracker per segment: the paper's future work (docs/model.md §7).

## Description

``S`` constant-curvature segments (2 or 3) are stacked, each driven by its own three tendons
(:mod:`cc_rl.multi_segment.kinematics`). The agent commands the ``3 S`` normalised tendon speeds; it sees what a
real controller would see: the Extended Kalman Filter estimate of all ``3 S`` tendon lengths fed by
noisy position trackers at segment ends (by default one at the end of every segment, the tip being
the last; :mod:`cc_rl.multi_segment.ekf`), the whole body estimated from them, and a tracker of the
spheres. The tip must reach a goal while the TRUE body (a polyline of ``n_body_points`` backbone
points per segment, radius ``arm.body_radius_m``) stays clear of the spheres. Every segment has the
arm of ``arm`` (tendon distance, rest length, tendon limits, motor limit) unless ``segment_arms``
gives it its own (a shorter, stiffer distal section is the common design); ``env.arm`` is the
:class:`~cc_rl.multi_segment.kinematics.SegmentedArm`. The step runs in the batched env's compiled
kernels over a batch of one (:class:`cc_rl.envs.multi_segment_core.MultiSegmentBatch`), so this env
and :mod:`cc_rl.envs.multi_segment_vector` give the same numbers; ``compiled=False`` runs the numpy
reference step (around the same compiled points, EKF update and field of :mod:`cc_rl._nb.chain`),
which the tests hold both to. The one-segment arm is ``cc_rl/TendonArmAvoid-v1``.

Two ids: ``cc_rl/MultiSegmentArmAvoid-v1`` (the action is the command) and
``cc_rl/MultiSegmentArmAvoidResidual-v1`` (the action is a residual on the whole-body potential field
of :mod:`cc_rl.multi_segment.planner`, ``base_planner`` one of ``tuned`` (default; its gains were
tuned on one segment), ``paper`` or ``tip-only``, computed on the observation as a policy reads it;
a zero residual reproduces the field exactly).

## Action Space

``Box(-1, 1, (3 S,), float32)``: entry ``3 j + i`` is the speed of tendon ``i`` (at 90°, 210°, 330°)
of segment ``j`` (0 at the base) as a fraction of that segment's ``max_tendon_speed_m_s``. Finite values outside
[-1, 1] are clipped; NaN/inf or a wrong shape raise ``ValueError`` and leave the state untouched.
Residual variant: applied ``a = clip(base + residual_scale * clip(r, -1, 1), -1, 1)``.

## Observation Space

``Box(low, high, (D,), float32)``, ``D = 18 S + 4 m + 12 K + 6`` (``+ 3 S`` residual) for ``S``
segments, ``m`` trackers and ``K = max_obstacles`` slots: 86 entries (direct) or 92 (residual) with
``S = 2``, ``m = 2``, ``K = 3``. The scales are the one-segment env's; :func:`obs_layout` gives the
slices. No entry is computed from the hidden true state.

| name | size | scale | bounds | meaning |
|------|------|-------|--------|---------|
| q_hat | 3S | ``(q - c) / h`` | ±2 | EKF estimate of the tendon lengths (segment by segment); ``c``, ``h`` = centre and half-width of each segment's tendon limits |
| q_std_log | 3S | ``log10(std / 1 mm)`` | ±3 | standard deviation of the estimate (sqrt of the EKF covariance diagonal) |
| tracker_reading | 3m | / 0.1 m | ±5 | latest reading of each tracker (zeros when missing, and at reset), in the order of ``trackers`` |
| tracker_valid | m | - | [0, 1] | 1 if that tracker's reading arrived this step |
| psp_hat | 9S | / 0.1 m | ±5 | estimated points subjected to potential, ``xi = 1, 2/3, 1/3`` of every segment, tip segment first |
| goal | 3 | / 0.1 m | ±5 | goal of the tip (base frame) |
| goal_error_hat | 3 | / 0.05 m | ±5 | goal minus the estimated tip |
| obstacles | 12K | as one segment | as one segment | per slot: tracked centre (3, / 0.1 m), tracked velocity (3, / 0.05 m/s), radius (1, / 0.01 m), present flag (1), estimated clearance of the ESTIMATED body (``10 S + 1`` points) to the tracked sphere (1, / 0.05 m, [-1, 4]), unit vector from its closest point to the tracked centre (3); an empty slot is zeros with clearance 4 |
| prev_action | 3S | - | ±1 | previous applied action |
| base_action | 3S | - | ±1 | residual variant only: the base field's action for this step |

## Rewards

The one-segment task's (``task`` config, :class:`cc_rl.config.TaskConfig`), on the TRUE arm:
``r = -distance_weight min(e / distance_scale_m, 1) - goal_weight [e >= goal_tolerance_m]
- effort_weight mean(a²) - collision_penalty * collided``, with ``reward_mode`` ``"penalty"`` (a
collision ends the episode and pays ``(T + 1) c_max``) or ``"constrained"`` (``info["cost"]`` only).

## Starting State

Drawn by :func:`cc_rl.multi_segment.scenarios.sample_episode` at ``reset(seed=...)``: true tendon
lengths, initial EKF estimate (``P0 = ekf.p0_m2 I``), goal, sphere paths and every noise sample.
Every episode carries an avoidability certificate (``env.episode.certificate_q``, hidden truth): a
configuration of all ``3 S`` tendons such that moving towards it at the motor limit, then holding it,
keeps the whole true body clear of every sphere for the whole episode.

## Episode End

``terminated``: the true body collides in ``"penalty"`` mode; ``truncated``: ``task.max_episode_steps``.

## Info

As the one-segment env: ``cost``, ``is_success``, ``clearance_m``, ``collided``, ``ever_collided``,
``tip_error_m``, ``est_tendon_error_m``, ``est_tip_error_m``, ``applied_action`` (3S), and in the
residual variant ``base_action`` and ``residual_action`` (3S).

## Scenarios

``scenario`` = one of :data:`cc_rl.multi_segment.scenarios.SCENARIOS`: ``random`` (1-3 spheres
crossing near the body), ``middle-crossing`` (a sphere crossing the middle of the arm),
``opposite-bends`` (a C-shaped goal whose proximal segment a slow sphere blocks).

## Arguments

``gymnasium.make("cc_rl/MultiSegmentArmAvoid-v1", segments=2, render_mode=None, config=None, **kwargs)``:
:func:`default_config` overridden by ``config`` then by ``kwargs`` (nested by section or flat field
names, as the one-segment env). ``reset(seed=None, options=None)``; ``options={"episode": ep}``
replays a :class:`~cc_rl.multi_segment.scenarios.MultiSegmentEpisode`.

## Version History

* v1: initial release (the one-segment task v1's reward, observation scales and certificate).
"""  # noqa: E501 (the observation table's rows are longer)

from __future__ import annotations

import dataclasses
from typing import Any, Dict, Mapping, Optional, Tuple, Union

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from cc_rl._nb.chain import points_jacobians
from cc_rl.config import BASE_PLANNERS, ArmConfig, EKFConfig, PlannerConfig, SensorConfig, TaskConfig, base_planner_config, from_dict
from cc_rl.envs.layout import (
    CLEARANCE_OBS_MAX,
    CLEARANCE_SCALE_M,
    GOAL_ERROR_SCALE_M,
    N_EST_BODY_POINTS,
    OBSTACLE_SLOT,
    POS_SCALE_M,
    RADIUS_SCALE_M,
    SLOT_CENTRE,
    SLOT_CLEARANCE,
    SLOT_DIRECTION,
    SLOT_PRESENT,
    SLOT_RADIUS,
    SLOT_VELOCITY,
    STD_REF_M,
    VEL_SCALE_M_S,
    as_real_array,
    obs_bounds,
)
from cc_rl.envs.layout import (
    obs_layout as one_segment_layout,
)
from cc_rl.envs.multi_segment_core import CLEARANCE_NO_SPHERE_M, MultiSegmentBatch, observed_psps, step_reward, task_params, tendon_scales
from cc_rl.envs.tendon_arm_avoid import episode_option, merge_config
from cc_rl.multi_segment import kinematics as ms
from cc_rl.multi_segment import scenarios as mss
from cc_rl.multi_segment.ekf import MultiSegmentEKF
from cc_rl.multi_segment.mpc import MAX_SEGMENTS, chain_points
from cc_rl.multi_segment.planner import planner_action_one
from cc_rl.reference.obstacles import polyline_distance

__all__ = ["MultiSegmentArmAvoidEnv", "MultiSegmentArmAvoidResidualEnv", "default_config", "obs_layout", "decode_observation"]

_SECTIONS = {"arm": ArmConfig, "sensor": SensorConfig, "ekf": EKFConfig, "planner": PlannerConfig, "task": TaskConfig}
_TOP = (
    "segments",
    "segment_arms",
    "scenario",
    "max_obstacles",
    "n_body_points",
    "trackers",
    "tracker_noise_std_m",
    "residual_scale",
    "base_planner",
    "compiled",
)
_FLAT = {f.name: sec for sec, cls in _SECTIONS.items() for f in dataclasses.fields(cls)}


def closest_points_on_polylines(points: np.ndarray, centres: np.ndarray) -> np.ndarray:
    """For each polyline ``points`` (n, M, 3) and each of its centres ``centres`` (n, K, 3), the
    polyline's point nearest the centre (n, K, 3) (m): on its nearest chord, as the one-segment step's
    clearance feature (``_nb.geometry.segment_closest`` over the chords)."""
    a, ab = points[:, None, :-1], (points[:, 1:] - points[:, :-1])[:, None]  # (n, 1, C, 3)
    c = centres[:, :, None, :]  # (n, K, 1, 3)
    h = np.clip(np.sum((c - a) * ab, axis=-1) / np.maximum(np.sum(ab * ab, axis=-1), 1e-300), 0.0, 1.0)
    closest = a + h[..., None] * ab  # (n, K, C, 3)
    best = np.argmin(np.sum((c - closest) ** 2, axis=-1), axis=-1)  # (n, K)
    return np.take_along_axis(closest, best[:, :, None, None], axis=2)[:, :, 0]


def default_config() -> Dict[str, Any]:
    """Every knob of the env, once (units in the names; the sections are :mod:`cc_rl.config`'s).

    * ``segments`` (int): ``S``, 2 or 3 (one segment is ``cc_rl/TendonArmAvoid-v1``).
    * ``segment_arms`` (list or None): None, every segment is ``arm``; else one entry per segment,
      base first: a dict of the :data:`cc_rl.multi_segment.kinematics.SEGMENT_FIELDS` that segment sets for
      itself over ``arm`` (``tendon_distance_m``, ``rest_length_m``, ``tendon_min_m``, ``tendon_max_m``,
      ``max_tendon_speed_m_s``), or None. ``body_radius_m`` and ``dt_s`` are the whole arm's.
    * ``scenario`` (str): :data:`cc_rl.multi_segment.scenarios.SCENARIOS`.
    * ``max_obstacles`` (int): sphere slots K of the observation (the scenarios use up to 3).
    * ``n_body_points`` (int): backbone points per segment of the true body's polyline (the joints
      counted once).
    * ``trackers`` (list of int or None): the segments whose END carries a position tracker, distinct,
      in [0, S - 1] (None: every segment's; the tip is segment S - 1's end).
    * ``tracker_noise_std_m`` (list of float or None): each tracker's noise std (m; None: the sensor's
      ``tip_noise_std_m`` for every one). The EKF assumes ``ekf.r_m2`` for every tracker.
    * ``residual_scale`` (float or None): None = the action is the command; a number = residual variant.
    * ``base_planner`` (str): the residual variant's base field, one of ``tuned``, ``paper``, ``tip-only``.
    * ``compiled`` (bool): True, the step in compiled code (the batched env's kernels over a batch of
      one, :class:`cc_rl.envs.multi_segment_core.MultiSegmentBatch`: the batched env's numbers); False,
      the numpy reference step around the same compiled chain, EKF update and field, about 20x slower,
      which the tests hold the compiled one to.
    * ``arm`` (ArmConfig): every segment's tendon distance, tendon limits, motor limit (unless
      ``segment_arms`` sets them); the body radius and dt of the whole arm.
    * ``sensor`` (SensorConfig): ``tip_noise_std_m`` is every tracker's noise unless ``tracker_noise_std_m``
      is given, ``missing_reading_prob`` every tracker's; the sphere tracker's noise.
    * ``ekf`` (EKFConfig): P0, Q, R (R for every tracker).
    * ``planner`` (PlannerConfig): fields overriding the base field's preset (``None`` = the preset's).
    * ``task`` (TaskConfig): episode length, goal tolerance, reward mode and weights.
    """
    cfg: Dict[str, Any] = {
        "segments": 2,
        "segment_arms": None,
        "scenario": "random",
        "max_obstacles": 3,
        "n_body_points": mss.N_POINTS_PER_SEGMENT,
        "trackers": None,
        "tracker_noise_std_m": None,
        "residual_scale": None,
        "base_planner": "tuned",
        "compiled": True,
    }
    for sec, cls in _SECTIONS.items():
        cfg[sec] = dataclasses.asdict(cls())
    cfg["planner"] = {k: None for k in cfg["planner"]}
    return cfg


def obs_layout(n_segments: int, n_trackers: int, max_obstacles: int, residual: bool) -> Dict[str, slice]:
    """The observation's named slices (module docstring's table, in order)."""
    S, m, K = n_segments, n_trackers, max_obstacles
    sizes = [
        ("q_hat", 3 * S),
        ("q_std_log", 3 * S),
        ("tracker_reading", 3 * m),
        ("tracker_valid", m),
        ("psp_hat", 9 * S),
        ("goal", 3),
        ("goal_error_hat", 3),
        ("obstacles", OBSTACLE_SLOT * K),
        ("prev_action", 3 * S),
    ] + ([("base_action", 3 * S)] if residual else [])
    out, at = {}, 0
    for name, n in sizes:
        out[name] = slice(at, at + n)
        at += n
    return out


def decode_observation(
    obs: np.ndarray, layout: Dict[str, slice], n_segments: int, max_obstacles: int, arm: Union[ArmConfig, ms.SegmentedArm]
) -> Dict[str, np.ndarray]:
    """One observation (D,) back in SI units (float64): ``q_hat`` (S, 3) and ``q_std`` (3S,) m, ``goal``
    (3,) m, ``obstacle_pos`` (K, 3) m, ``obstacle_vel`` (K, 3) m/s, ``obstacle_radius`` (K,) m,
    ``obstacle_present`` (K,) bool; ``base_action`` (3S,) in the residual layout. Exact up to the
    float32 rounding and the bounds' clipping."""
    o = np.asarray(obs, dtype=np.float64)
    if o.shape != (max(s.stop for s in layout.values()),):
        raise ValueError(f"observation must have shape ({max(s.stop for s in layout.values())},), got {o.shape}")
    c, h = tendon_scales(ms.segmented(arm, n_segments))
    slots = o[layout["obstacles"]].reshape(max_obstacles, OBSTACLE_SLOT)
    out = {
        "q_hat": (o[layout["q_hat"]] * h + c).reshape(n_segments, 3),
        "q_std": STD_REF_M * 10.0 ** o[layout["q_std_log"]],
        "goal": o[layout["goal"]] * POS_SCALE_M,
        "obstacle_pos": slots[:, SLOT_CENTRE : SLOT_CENTRE + 3] * POS_SCALE_M,
        "obstacle_vel": slots[:, SLOT_VELOCITY : SLOT_VELOCITY + 3] * VEL_SCALE_M_S,
        "obstacle_radius": slots[:, SLOT_RADIUS] * RADIUS_SCALE_M,
        "obstacle_present": slots[:, SLOT_PRESENT] > 0.5,
    }
    if "base_action" in layout:
        out["base_action"] = o[layout["base_action"]]
    return out


def _bounds(layout: Dict[str, slice], K: int) -> Tuple[np.ndarray, np.ndarray]:
    n = max(s.stop for s in layout.values())
    lo, hi = np.empty(n, np.float32), np.empty(n, np.float32)
    for name, b in (("q_hat", 2.0), ("q_std_log", 3.0), ("tracker_reading", 5.0), ("psp_hat", 5.0), ("goal", 5.0), ("goal_error_hat", 5.0)):
        lo[layout[name]], hi[layout[name]] = -b, b
    lo[layout["tracker_valid"]], hi[layout["tracker_valid"]] = 0.0, 1.0
    lo[layout["prev_action"]], hi[layout["prev_action"]] = -1.0, 1.0
    if "base_action" in layout:
        lo[layout["base_action"]], hi[layout["base_action"]] = -1.0, 1.0
    one_lo, one_hi = obs_bounds(1)  # one obstacle slot of the one-segment table: the same entries and bounds
    slot = one_segment_layout(1)["obstacles"]
    slot_lo, slot_hi = one_lo[slot], one_hi[slot]
    lo[layout["obstacles"]], hi[layout["obstacles"]] = np.tile(slot_lo, K), np.tile(slot_hi, K)
    return lo, hi


def _check_config(cfg: Dict[str, Any]) -> Tuple[int, Tuple[int, ...], np.ndarray, ms.SegmentedArm]:
    S = cfg["segments"]
    if isinstance(S, bool) or not isinstance(S, (int, np.integer)) or not 2 <= S <= MAX_SEGMENTS:
        hint = " (one segment is cc_rl/TendonArmAvoid-v1)" if S == 1 else ""
        raise ValueError(f"segments must be an int in [2, {MAX_SEGMENTS}]{hint}, got {S!r}")
    S = int(S)
    trackers = tuple(range(S)) if cfg["trackers"] is None else cfg["trackers"]
    if (
        isinstance(trackers, (str, bytes))
        or not hasattr(trackers, "__len__")
        or not trackers
        or any(isinstance(t, bool) or not isinstance(t, (int, np.integer)) or not 0 <= t < S for t in trackers)
        or len(set(trackers)) != len(trackers)
    ):
        raise ValueError(
            f"trackers must be a non-empty list of distinct segment indices in [0, {S - 1}] "
            f"(a tracker at each one's end), got {cfg['trackers']!r}"
        )
    trackers = tuple(int(t) for t in trackers)
    std = cfg["tracker_noise_std_m"]
    if std is None:
        std = [cfg["sensor"]["tip_noise_std_m"]] * len(trackers)
    try:
        std_a = np.asarray(std, dtype=np.float64)
    except (TypeError, ValueError):
        std_a = np.full(0, np.nan)
    if std_a.shape != (len(trackers),) or not np.all(np.isfinite(std_a)) or np.any(std_a < 0):
        raise ValueError(
            f"tracker_noise_std_m must hold one finite std >= 0 (m) per tracker ({len(trackers)}: {list(trackers)}), got {std!r}"
        )
    K, n = cfg["max_obstacles"], cfg["n_body_points"]
    for name, v, low in (("max_obstacles", K, 1), ("n_body_points", n, 2)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < low:
            raise ValueError(f"{name} must be an int >= {low}, got {v!r}")
    if cfg["base_planner"] not in BASE_PLANNERS:
        raise ValueError(f"base_planner must be one of {list(BASE_PLANNERS)} on a multi-segment arm, got {cfg['base_planner']!r}")
    return S, trackers, std_a, ms.SegmentedArm.from_overrides(from_dict(ArmConfig, cfg["arm"]), S, cfg["segment_arms"])


class MultiSegmentArmAvoidEnv(gym.Env):
    """An arm of S tendon-driven segments reaching a goal among moving spheres, from EKF estimates of
    trackers at the segment ends. See the module docstring for spaces, reward, info and scenarios."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 40}
    _default_residual_scale: Optional[float] = None
    residual = False

    def __init__(self, render_mode: Optional[str] = None, config: Optional[Mapping[str, Any]] = None, **kwargs: Any) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or one of {self.metadata['render_modes']}, got {render_mode!r}")
        self.render_mode = render_mode
        cfg = default_config()
        cfg["residual_scale"] = self._default_residual_scale
        merge_config(cfg, config, "config", _TOP, _SECTIONS, _FLAT)
        merge_config(cfg, kwargs, "keyword arguments", _TOP, _SECTIONS, _FLAT)
        rs = cfg["residual_scale"]
        if self.residual and (isinstance(rs, bool) or not isinstance(rs, (int, float)) or not np.isfinite(rs) or rs <= 0):
            raise ValueError(f"residual_scale must be a finite number > 0 for the residual variant, got {rs!r}")
        self.n_segments, self.trackers, self.tracker_noise_std_m, self.arm = _check_config(cfg)
        self.config = cfg
        self.scenario = mss.scenario_by_name(cfg["scenario"])
        room = self.arm.tendon_max_m[:, 0] - self.arm.tendon_min_m[:, 0]
        narrow = np.flatnonzero(room <= 2.0 * self.scenario.start_limit_margin_m)
        if len(narrow):
            raise ValueError(
                f"segment {int(narrow[0])}'s tendon range ({1000 * room[narrow[0]]:.1f} mm) leaves no start configuration: "
                f"scenario {self.scenario.name!r} starts every tendon {1000 * self.scenario.start_limit_margin_m:.1f} mm inside its limits"
            )
        self.sensor = from_dict(SensorConfig, cfg["sensor"])
        self.ekf_config = from_dict(EKFConfig, cfg["ekf"])
        self.task = from_dict(TaskConfig, cfg["task"])
        self._task_prm = task_params(self.task)
        self.planner = dataclasses.replace(
            base_planner_config(cfg["base_planner"]), **{k: v for k, v in cfg["planner"].items() if v is not None}
        )
        self.max_obstacles, self.n_body_points = int(cfg["max_obstacles"]), int(cfg["n_body_points"])
        self.layout = obs_layout(self.n_segments, len(self.trackers), self.max_obstacles, self.residual)
        self._obs_low, self._obs_high = _bounds(self.layout, self.max_obstacles)
        self.observation_space = spaces.Box(self._obs_low, self._obs_high, dtype=np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, (3 * self.n_segments,), dtype=np.float32)
        S = self.n_segments
        self._psp_seg, self._psp_xi = observed_psps(S)
        self._tracker_seg, self._ends_xi = np.asarray(self.trackers), np.ones(len(self.trackers))
        self._tip_seg, self._tip_xi = np.array([S - 1]), np.ones(1)
        self._done = True  # no episode until reset
        self.episode: Optional[mss.MultiSegmentEpisode] = None
        self._renderer: Any = None
        if not isinstance(cfg["compiled"], (bool, np.bool_)):
            raise ValueError(f"compiled must be True or False, got {cfg['compiled']!r}")
        # the compiled step: this env's configuration over a batch of one (it reads the attributes above)
        self._batch = MultiSegmentBatch(self, 1) if cfg["compiled"] else None

    # ------------------------------------------------------------------ what tests and analysis read
    @property
    def true_tendon_lengths(self) -> np.ndarray:
        """The true tendon lengths (S, 3) m (a copy; hidden truth: for oracles and analysis only)."""
        return self._batch.q[0].copy() if self._batch is not None else self._q.copy()

    @property
    def ekf(self) -> MultiSegmentEKF:
        """The EKF of the current episode (its ``x``, ``P`` and ``trackers``); with ``compiled`` a
        filter at its state (stepping it does not step the env)."""
        b = self._batch
        if b is None:
            return self._ekf
        return MultiSegmentEKF(
            b.x[0].reshape(self.n_segments, 3), self.trackers, self.ekf_config, self.arm.dt_s, self.arm.tendon_distance_m,
            bounds=(self.arm.tendon_min_m, self.arm.tendon_max_m), compiled=True, P0=b.P[0],
        )  # fmt: skip

    @property
    def elapsed_steps(self) -> int:
        """Steps taken in the current episode."""
        return int(self._batch.t[0]) if self._batch is not None else self._t

    # ------------------------------------------------------------------ the pipeline, step by step
    def _tracked(self, t: int) -> Tuple[np.ndarray, np.ndarray]:
        ep = self.episode
        assert ep is not None
        return ep.obstacle_pos[t] + ep.obstacle_pos_noise[t], ep.obstacle_vel[t] + ep.obstacle_vel_noise[t]

    def _points(self, q: np.ndarray, seg: np.ndarray, xi: np.ndarray) -> np.ndarray:
        return points_jacobians(q, seg, xi, self.arm.tendon_distance_m)[0]

    def _true_clearance(self) -> float:
        ep = self.episode
        assert ep is not None
        p = ep.obstacle_present
        if not p.any():
            return CLEARANCE_NO_SPHERE_M
        body = chain_points(self._q, self.n_body_points, self.arm.tendon_distance_m)
        dist = polyline_distance(body[None], ep.obstacle_pos[self._t, p])[0]
        return float(np.min(dist - ep.obstacle_radius[p] - self.arm.body_radius_m))

    def _base_action(self, obs: np.ndarray) -> np.ndarray:
        """The base field's normalised action (3S,) on the observation ``obs`` (its estimate and tracked
        spheres as a policy reads them: the field policy on the same observation gives the same action)."""
        dec = decode_observation(obs, self.layout, self.n_segments, self.max_obstacles, self.arm)
        u = planner_action_one(dec["q_hat"], dec["goal"], dec["obstacle_pos"], dec["obstacle_present"], self.planner, self.arm)
        return np.clip(u.reshape(-1) / self.arm.max_tendon_speed_m_s.reshape(-1), -1.0, 1.0)

    def _observation(self) -> np.ndarray:
        ep, arm, L = self.episode, self.arm, self.layout
        assert ep is not None
        d = arm.tendon_distance_m
        q_hat = self._ekf.x
        o = np.zeros(self._obs_low.shape, np.float64)
        c, h = tendon_scales(arm)
        o[L["q_hat"]] = (q_hat.reshape(-1) - c) / h
        o[L["q_std_log"]] = np.log10(np.sqrt(np.maximum(np.diag(self._ekf.P), 1e-300)) / 1e-3)
        o[L["tracker_reading"]] = self._readings.reshape(-1) / POS_SCALE_M
        o[L["tracker_valid"]] = self._valid
        o[L["psp_hat"]] = self._points(q_hat, self._psp_seg, self._psp_xi).reshape(-1) / POS_SCALE_M
        tip_hat = self._points(q_hat, self._tip_seg, self._tip_xi)[0]
        o[L["goal"]] = ep.goal / POS_SCALE_M
        o[L["goal_error_hat"]] = (ep.goal - tip_hat) / GOAL_ERROR_SCALE_M
        centres, vels = self._tracked(self._t)
        est = chain_points(q_hat, N_EST_BODY_POINTS, d)  # the estimated body's polyline, (10 S + 1, 3)
        slots = o[L["obstacles"]].reshape(self.max_obstacles, OBSTACLE_SLOT)
        nearest = closest_points_on_polylines(est[None], centres[None])[0]
        for k in range(self.max_obstacles):
            if not ep.obstacle_present[k]:
                slots[k, SLOT_CLEARANCE] = CLEARANCE_OBS_MAX
                continue
            closest = nearest[k]
            diff = centres[k] - closest
            dist = float(np.linalg.norm(diff))
            slots[k, SLOT_CENTRE : SLOT_CENTRE + 3] = centres[k] / POS_SCALE_M
            slots[k, SLOT_VELOCITY : SLOT_VELOCITY + 3] = vels[k] / VEL_SCALE_M_S
            slots[k, SLOT_RADIUS] = ep.obstacle_radius[k] / RADIUS_SCALE_M
            slots[k, SLOT_PRESENT] = 1.0
            slots[k, SLOT_CLEARANCE] = (dist - ep.obstacle_radius[k] - arm.body_radius_m) / CLEARANCE_SCALE_M
            slots[k, SLOT_DIRECTION : SLOT_DIRECTION + 3] = diff / dist if dist > 0.0 else 0.0
        o[L["obstacles"]] = slots.reshape(-1)
        o[L["prev_action"]] = self._prev_action
        out = np.clip(o, self._obs_low, self._obs_high).astype(np.float32)
        if self.residual:  # the base of this step, on the observation as the agent reads it
            self._base = self._base_action(out)
            out[L["base_action"]] = self._base
        return out

    def _true_tip(self) -> np.ndarray:
        return self._points(self._q, self._tip_seg, self._tip_xi)[0]

    def _info(self, collided: bool, cost: float, tip: np.ndarray) -> Dict[str, Any]:
        """The step's info (module docstring); ``tip``: the true tip now (m)."""
        ep = self.episode
        assert ep is not None
        e = float(np.linalg.norm(tip - ep.goal))
        info: Dict[str, Any] = {
            "cost": np.float64(cost),
            "is_success": np.array(not self._ever_collided and e < self.task.goal_tolerance_m),
            "clearance_m": np.float64(self._clearance),
            "collided": np.array(collided),
            "ever_collided": np.array(self._ever_collided),
            "tip_error_m": np.float64(e),
            "est_tendon_error_m": np.float64(np.linalg.norm(self._ekf.x - self._q)),
            "est_tip_error_m": np.float64(np.linalg.norm(self._points(self._ekf.x, self._tip_seg, self._tip_xi)[0] - tip)),
            "applied_action": self._prev_action.copy(),
        }
        return info

    # ------------------------------------------------------------------ gymnasium API
    def reset(self, *, seed: Optional[int] = None, options: Optional[Dict[str, Any]] = None) -> Tuple[np.ndarray, Dict[str, Any]]:
        super().reset(seed=seed)
        episode = episode_from_options(options, self)
        if episode is None:
            episode, _ = mss.sample_episode(
                self.np_random,
                self.scenario,
                self.n_segments,
                self.arm,
                self.tracker_noise_std_m,
                self.sensor.missing_reading_prob,
                (self.sensor.obstacle_position_noise_std_m, self.sensor.obstacle_velocity_noise_std_m_s),
                self.task.max_episode_steps,
                self.max_obstacles,
                self.n_body_points,
            )
        self.episode = episode
        self._done = True  # until the new episode is set up: a reset that raises from here leaves nothing to step
        if self._batch is not None:
            info = _row_info(self._batch.reset_rows([0], [self.np_random], [episode]))
            self._clearance, self._ever_collided, self._done = float(info["clearance_m"]), False, False
            return self._batch.obs[0].copy(), info
        self._t = 0
        self._q = episode.q_true0.copy()
        self._ekf = MultiSegmentEKF(
            episode.q_hat0,
            self.trackers,
            self.ekf_config,
            self.arm.dt_s,
            self.arm.tendon_distance_m,
            bounds=(self.arm.tendon_min_m, self.arm.tendon_max_m),
            compiled=True,
        )
        self._readings = np.zeros((len(self.trackers), 3))
        self._valid = np.zeros(len(self.trackers))
        self._prev_action = np.zeros(3 * self.n_segments)
        self._ever_collided = False
        self._clearance = self._true_clearance()
        self._base = np.zeros(3 * self.n_segments)
        obs, info = self._observation(), self._info(False, 0.0, self._true_tip())
        if self.residual:  # the residual env's info has its base and residual from the first one, as on one segment
            info["base_action"], info["residual_action"] = self._base.copy(), np.zeros(3 * self.n_segments)
        self._done = False
        return obs, info

    def _apply(self, a: np.ndarray) -> Tuple[np.ndarray, float, bool, bool, Dict[str, Any]]:
        if self._batch is not None:
            obs, reward, term, trunc, infos = self._batch.step(a[None])
            info = _row_info(infos)
            terminated, truncated = bool(term[0]), bool(trunc[0])
            self._done = terminated or truncated
            self._clearance, self._ever_collided = float(info["clearance_m"]), bool(info["ever_collided"])
            return obs[0], float(reward[0]), terminated, truncated, info
        ep, arm, task = self.episode, self.arm, self.task
        assert ep is not None
        S = self.n_segments
        u = a.reshape(S, 3) * arm.max_tendon_speed_m_s
        self._q = np.clip(self._q + arm.dt_s * u, arm.tendon_min_m, arm.tendon_max_m)
        self._ekf.predict(u)  # the filter knows the command, not the end stops
        t = self._t
        ends = self._points(self._q, self._tracker_seg, self._ends_xi)
        seen = ~ep.reading_missing[t]
        self._valid = seen.astype(np.float64)
        self._readings = np.where(seen[:, None], ends + ep.tracker_noise[t], 0.0)
        self._ekf.update([self._readings[k].copy() if self._valid[k] else None for k in range(len(self.trackers))])
        self._t = t + 1
        self._prev_action = a
        self._clearance = self._true_clearance()
        collided = self._clearance < 0.0
        self._ever_collided = self._ever_collided or collided
        tip = self._true_tip()
        e = float(np.linalg.norm(tip - ep.goal))
        reward = step_reward(e, a, collided, self._task_prm)  # the batched env's reward, the same function
        terminated = bool(collided and task.terminate_on_collision)
        truncated = bool(not terminated and self._t >= task.max_episode_steps)
        self._done = terminated or truncated
        info = self._info(collided, 1.0 if collided else 0.0, tip)
        return self._observation(), float(reward), terminated, truncated, info

    def _check_running(self) -> None:
        if self.episode is None:
            raise gym.error.ResetNeeded("call reset() before step()")
        if self._done:  # the episode's sphere paths and noise end here; nothing has moved
            raise gym.error.ResetNeeded("the episode has ended (terminated or truncated): call reset() before step()")

    def step(self, action: Any) -> Tuple[np.ndarray, float, bool, bool, Dict[str, Any]]:
        self._check_running()
        a = _checked_action(action, self.n_segments)
        return self._apply(np.clip(a, -1.0, 1.0))

    # ------------------------------------------------------------------ rendering
    def render(self) -> Optional[np.ndarray]:
        """``rgb_array``: the frame (H, W, 3) uint8 (true body, estimate, PSPs, true spheres, goal)."""
        if self.render_mode is None:
            gym.logger.warn("render() called with render_mode=None; pass render_mode='rgb_array' to make()")
            return None
        ep = self.episode
        if ep is None:
            raise gym.error.ResetNeeded("call reset() before render()")
        if self._renderer is None:
            from cc_rl.envs.render import Renderer

            extent_m = 0.65 * float(np.sum(self.arm.rest_length_m))  # about the arm's reach
            self._renderer = Renderer(self.arm.segments[0], extent_m=extent_m)
        d = self.arm.tendon_distance_m
        q, x, t = self.true_tendon_lengths, self.ekf.x, self.elapsed_steps
        psp = self._points(x, self._psp_seg, self._psp_xi)
        readout = f"t = {t * self.arm.dt_s:5.2f} s   clearance {1000 * self._clearance:6.1f} mm" + (
            "   COLLIDED" if self._ever_collided else ""
        )
        return self._renderer.render_polylines(
            chain_points(q, self.n_body_points, d),
            chain_points(x, self.n_body_points, d),
            psp,
            ep.obstacle_pos[t],
            ep.obstacle_radius,
            ep.obstacle_present,
            ep.goal,
            readout,
        )

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


class MultiSegmentArmAvoidResidualEnv(MultiSegmentArmAvoidEnv):
    """Residual variant: the action is a residual ``r`` on the whole-body field (``base_planner``),
    applied ``a = clip(base + residual_scale * clip(r, -1, 1), -1, 1)`` (default scale 2: any action
    is reachable from any base)."""

    _default_residual_scale = 2.0
    residual = True

    def step(self, action: Any) -> Tuple[np.ndarray, float, bool, bool, Dict[str, Any]]:
        self._check_running()
        r = np.clip(_checked_action(action, self.n_segments), -1.0, 1.0)
        base = self._batch.base[0].copy() if self._batch is not None else self._base
        applied = np.clip(base + float(self.config["residual_scale"]) * r, -1.0, 1.0)
        obs, reward, terminated, truncated, info = self._apply(applied)
        info["base_action"], info["residual_action"] = base.copy(), r
        return obs, reward, terminated, truncated, info


def _row_info(infos: Dict[str, np.ndarray]) -> Dict[str, Any]:
    """The single env's info from a batch of one's info arrays: the same keys, in order, and types
    (``np.float64`` numbers, 0-d bool arrays, float64 action arrays)."""
    out: Dict[str, Any] = {}
    for k, v in infos.items():
        if v.dtype == bool:
            out[k] = np.array(bool(v[0]))
        elif v.ndim == 1:
            out[k] = np.float64(v[0])
        else:
            out[k] = np.array(v[0], dtype=np.float64)
    return out


def _checked_action(action: Any, n_segments: int) -> np.ndarray:
    a = as_real_array(action, f"action must be {3 * n_segments} real numbers (three tendon speeds per segment)")
    if a.shape != (3 * n_segments,):
        raise ValueError(f"action must have shape ({3 * n_segments},) (three tendon speeds per segment), got shape {a.shape}")
    a = a.astype(np.float64)
    if not np.all(np.isfinite(a)):
        raise ValueError(f"action must be finite, got {a.tolist()}; the state is unchanged")
    return a


def episode_from_options(options: Optional[Dict[str, Any]], env: MultiSegmentArmAvoidEnv) -> Optional[mss.MultiSegmentEpisode]:
    """The episode of ``reset(options={"episode": ep})`` if it is one of this arm, or None."""
    ep = episode_option(options, mss.MultiSegmentEpisode, "a MultiSegmentEpisode (e.g. env.episode of this env)")
    if ep is None:
        return None
    S, m, K, T = env.n_segments, len(env.trackers), env.max_obstacles, env.task.max_episode_steps
    if ep.q_true0.shape != (S, 3) or ep.tracker_noise.shape != (T, m, 3) or ep.obstacle_pos.shape != (T + 1, K, 3):
        raise ValueError(
            f"options['episode'] is of another arm: q {ep.q_true0.shape}, tracker noise {ep.tracker_noise.shape}, spheres "
            f"{ep.obstacle_pos.shape}; this env has {S} segments, {m} trackers, {K} slots, {T} steps"
        )
    lo, hi = env.arm.tendon_min_m, env.arm.tendon_max_m
    for name in ("q_true0", "q_hat0", "q_goal", "certificate_q"):
        q = getattr(ep, name)
        if np.any(q < lo) or np.any(q > hi):
            raise ValueError(f"options['episode'] is of another arm: its {name} leaves this arm's tendon limits (segment_arms)")
    return ep
