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

True (mismatched) kinematics: the true backbone point is ``kinematics.position(scale * q, xi,
d_true)`` -- same curvature and bending plane as the nominal model with ``d_true``, arc length
``scale * mean(q)`` (see :func:`true_position`).
"""

from __future__ import annotations

import copy
import dataclasses
import math
import sys
import time
from pathlib import Path as FsPath
from typing import Any, Dict, Mapping, Optional, Tuple, Union

import numpy as np
from numba import njit

from cc_rl import _numba_cache, _pcg64, kinematics
from cc_rl.config import ArmConfig, EKFConfig, SensorConfig, from_dict
from cc_rl.resources import config_dir, read_yaml
from cc_rl.obstacles import BouncePath, LinearPath, first_clear_polyline, polyline_dist2_point, polyline_distance, trajectory

_numba_cache.install()  # caches stamped with the whole package (see there)

# How :func:`sample_episode` is fast (it returns exactly what the plain reference code
# :func:`_sample_once` + :func:`_reject_reason` returns -- same specs bit for bit, same rng use):
# * one compiled kernel, :func:`sample_nb`, draws and judges every attempt; numba's Generator methods
#   are numpy's, so its rng calls (the reference's, in the same order) give the same numbers; the
#   noise, last in each attempt, comes from :mod:`cc_rl._pcg64` (numpy's PCG64 and ziggurat, the same
#   numbers) after the attempt is judged: a rejected attempt's noise is only counted;
# * every STORED value (start line, trajectories, goal) is computed with the reference's float
#   operations in the reference's order (:func:`_position_exact_nb` = kinematics.position), so it is
#   bit-identical;
# * the accept/reject DECISIONS (goal distance, initial clearance, base keep-out, avoidability) use
#   compiled kernels (:func:`_true_points_nb`, ...) whose distances agree with the numpy reference to
#   ~1e-16 m (ulps of 0.1 m values) but are not guaranteed bit-identical; a decision is taken from them
#   only if every compared value is more than ``_GUARD_M`` (1e-10 m) from its threshold, otherwise the
#   whole episode is redrawn by the reference code from the rng's saved state. So decisions are those
#   of the reference code exactly.
_GUARD_M = 1e-10

SCENARIO_DIR = config_dir() / "scenarios"
#: Names of the bundled scenarios (files ``configs/scenarios/<name>.yaml``).
SCENARIOS: Tuple[str, ...] = ("paper-tip", "paper-body", "random", "transient", "mismatch")
#: Where empty obstacle slots are parked (m): 1 m below the base, beyond any influence distance.
PARKED_POSITION_M = np.array([0.0, 0.0, -1.0])
#: Backbone points used for collision/avoidability checks (polyline, base first).
N_BODY_POINTS = 21
#: Coarser polyline for the avoidability search: 10 mm chords, whose sagitta (kappa L^2 / 8: 0.2 mm on
#: the nominal arm, 0.26 mm on the most mismatched one) the 3 mm margin of the bundled scenarios covers.
N_AVOID_POINTS = 11


# --------------------------------------------------------------------------------------------------
# Validation helpers
# --------------------------------------------------------------------------------------------------
def _fail(path: str, what: str, value: Any) -> None:
    raise ValueError(f"scenario field {path} {what}, got {value!r}")


def _num(path: str, v: Any, lo: float = -math.inf, hi: float = math.inf) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or not lo <= v <= hi:
        _fail(path, f"must be a finite number in [{lo}, {hi}]", v)
    return float(v)


def _range(path: str, v: Any, lo: float = -math.inf, hi: float = math.inf) -> Tuple[float, float]:
    if not isinstance(v, (list, tuple)) or len(v) != 2:
        _fail(path, "must be a [min, max] pair", v)
    a, b = _num(f"{path}[0]", v[0], lo, hi), _num(f"{path}[1]", v[1], lo, hi)
    if a > b:
        _fail(path, "must have min <= max", v)
    return (a, b)


def _choice(path: str, v: Any, options: Tuple[str, ...]) -> str:
    if v not in options:
        _fail(path, f"must be one of {list(options)}", v)
    return v


def _vec(path: str, v: Any, n: int = 3) -> Tuple[float, ...]:
    if not isinstance(v, (list, tuple)) or len(v) != n:
        _fail(path, f"must be a list of {n} numbers", v)
    return tuple(_num(f"{path}[{i}]", x) for i, x in enumerate(v))


def _build(cls: type, path: str, values: Any) -> Any:
    if values is None:
        values = {}
    if not isinstance(values, Mapping):
        _fail(path, "must be a mapping", values)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(values) - names)
    if unknown:
        raise ValueError(f"unknown scenario field(s) {[f'{path}.{u}' for u in unknown]}; valid fields of {path}: {sorted(names)}")
    return cls(**values)


# --------------------------------------------------------------------------------------------------
# Scenario
# --------------------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class StartSpec:
    """Initial true tendon lengths: ``fixed`` (``q_m`` +- uniform ``jitter_m`` per tendon) or ``random``
    (uniform within the limits shrunk by ``limit_margin_m``)."""

    mode: str = "random"
    q_m: Optional[Tuple[float, float, float]] = None
    jitter_m: float = 0.0
    limit_margin_m: float = 0.002

    def __post_init__(self) -> None:
        _choice("start.mode", self.mode, ("fixed", "random"))
        if self.mode == "fixed":
            if self.q_m is None:
                _fail("start.q_m", "is required when start.mode is 'fixed'", None)
            object.__setattr__(self, "q_m", _vec("start.q_m", self.q_m))
        _num("start.jitter_m", self.jitter_m, 0.0, 0.01)
        _num("start.limit_margin_m", self.limit_margin_m, 0.0, 0.01)


@dataclasses.dataclass(frozen=True)
class GoalSpec:
    """Goal = true tip of a goal configuration: ``fixed`` (``q_m`` +- ``jitter_m``) or ``random``
    (uniform within the limits), at least ``min_distance_m`` from the initial tip (random mode)."""

    mode: str = "random"
    q_m: Optional[Tuple[float, float, float]] = None
    jitter_m: float = 0.0
    min_distance_m: float = 0.0

    def __post_init__(self) -> None:
        _choice("goal.mode", self.mode, ("fixed", "random"))
        if self.mode == "fixed":
            if self.q_m is None:
                _fail("goal.q_m", "is required when goal.mode is 'fixed'", None)
            object.__setattr__(self, "q_m", _vec("goal.q_m", self.q_m))
        _num("goal.jitter_m", self.jitter_m, 0.0, 0.01)
        _num("goal.min_distance_m", self.min_distance_m, 0.0, 0.1)


@dataclasses.dataclass(frozen=True)
class EstimateSpec:
    """Initial EKF estimate: ``random`` (uniform within the limits, the paper), ``true`` (= q_true0) or
    ``offset`` (q_true0 + random sign * uniform ``offset_m`` per tendon, clipped to the limits)."""

    mode: str = "random"
    offset_m: Tuple[float, float] = (0.0, 0.0)

    def __post_init__(self) -> None:
        _choice("estimate.mode", self.mode, ("random", "true", "offset"))
        object.__setattr__(self, "offset_m", _range("estimate.offset_m", self.offset_m, 0.0, 0.03))


@dataclasses.dataclass(frozen=True)
class ObstacleSpec:
    """How the spheres are drawn (see the module docstring for the crossing geometry)."""

    count: Tuple[int, int] = (1, 1)
    radius_m: Tuple[float, float] = (0.005, 0.005)
    speed_m_s: Tuple[float, float] = (0.04, 0.04)
    bounce_prob: float = 0.0  # probability that a sphere bounces in the box instead of flying straight
    box_min_m: Tuple[float, float, float] = (-0.15, -0.15, 0.0)
    box_max_m: Tuple[float, float, float] = (0.15, 0.15, 0.2)
    ref_lambda: Tuple[float, float] = (0.0, 1.0)
    ref_xi: Tuple[float, float] = (0.3, 1.0)
    offset_m: Tuple[float, float] = (0.0, 0.015)
    elevation_rad: Tuple[float, float] = (0.0, 0.0)
    crossing_time_s: Tuple[float, float] = (2.0, 6.0)
    initial_clearance_m: Tuple[float, Optional[float]] = (0.03, None)  # max None = unbounded

    def __post_init__(self) -> None:
        c = self.count
        if not isinstance(c, (list, tuple)) or len(c) != 2 or any(isinstance(x, bool) or not isinstance(x, int) for x in c) or not 0 <= c[0] <= c[1]:
            _fail("obstacles.count", "must be a [min, max] pair of ints with 0 <= min <= max", c)
        object.__setattr__(self, "count", (int(c[0]), int(c[1])))
        object.__setattr__(self, "radius_m", _range("obstacles.radius_m", self.radius_m, 1e-4, 0.05))
        object.__setattr__(self, "speed_m_s", _range("obstacles.speed_m_s", self.speed_m_s, 0.0, 1.0))
        _num("obstacles.bounce_prob", self.bounce_prob, 0.0, 1.0)
        lo, hi = _vec("obstacles.box_min_m", self.box_min_m), _vec("obstacles.box_max_m", self.box_max_m)
        if any(h <= l for l, h in zip(lo, hi)):
            _fail("obstacles.box_max_m", "must exceed obstacles.box_min_m on every axis", hi)
        object.__setattr__(self, "box_min_m", lo)
        object.__setattr__(self, "box_max_m", hi)
        object.__setattr__(self, "ref_lambda", _range("obstacles.ref_lambda", self.ref_lambda, 0.0, 1.0))
        object.__setattr__(self, "ref_xi", _range("obstacles.ref_xi", self.ref_xi, 0.0, 1.0))
        object.__setattr__(self, "offset_m", _range("obstacles.offset_m", self.offset_m, 0.0, 0.2))
        object.__setattr__(self, "elevation_rad", _range("obstacles.elevation_rad", self.elevation_rad, 0.0, math.pi / 2))
        object.__setattr__(self, "crossing_time_s", _range("obstacles.crossing_time_s", self.crossing_time_s, 0.0, 1e4))
        ic = self.initial_clearance_m
        if not isinstance(ic, (list, tuple)) or len(ic) != 2:
            _fail("obstacles.initial_clearance_m", "must be a [min, max-or-null] pair", ic)
        a = _num("obstacles.initial_clearance_m[0]", ic[0], 0.0, 1.0)
        b = math.inf if ic[1] is None else _num("obstacles.initial_clearance_m[1]", ic[1], a, 1.0)
        object.__setattr__(self, "initial_clearance_m", (a, None if b == math.inf else b))


@dataclasses.dataclass(frozen=True)
class MismatchSpec:
    """True arm vs model: ``d_true = d * U(tendon_distance_scale)``, ``s_true = U(length_scale) * mean(q)``."""

    tendon_distance_scale: Tuple[float, float] = (1.0, 1.0)
    length_scale: Tuple[float, float] = (1.0, 1.0)

    def __post_init__(self) -> None:
        object.__setattr__(self, "tendon_distance_scale", _range("mismatch.tendon_distance_scale", self.tendon_distance_scale, 0.5, 1.5))
        object.__setattr__(self, "length_scale", _range("mismatch.length_scale", self.length_scale, 0.5, 1.5))


_SENSOR_FIELDS = tuple(f.name for f in dataclasses.fields(SensorConfig))


@dataclasses.dataclass(frozen=True)
class Scenario:
    """A validated scenario. Build with :func:`load_scenario` or :meth:`from_dict`; never mutate."""

    name: str
    description: str = ""
    start: StartSpec = dataclasses.field(default_factory=StartSpec)
    goal: GoalSpec = dataclasses.field(default_factory=GoalSpec)
    estimate: EstimateSpec = dataclasses.field(default_factory=EstimateSpec)
    obstacles: ObstacleSpec = dataclasses.field(default_factory=ObstacleSpec)
    mismatch: MismatchSpec = dataclasses.field(default_factory=MismatchSpec)
    sensor: Mapping[str, Any] = dataclasses.field(default_factory=dict)  # SensorConfig overrides
    avoid_margin_m: float = 0.003
    base_keepout_m: float = 0.02
    max_retries: int = 200

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            _fail("name", "must be a non-empty string", self.name)
        if not isinstance(self.description, str):
            _fail("description", "must be a string", self.description)
        for f, cls in (("start", StartSpec), ("goal", GoalSpec), ("estimate", EstimateSpec), ("obstacles", ObstacleSpec), ("mismatch", MismatchSpec)):
            v = getattr(self, f)
            if not isinstance(v, cls):
                object.__setattr__(self, f, _build(cls, f, v))
        if not isinstance(self.sensor, Mapping):
            _fail("sensor", "must be a mapping of SensorConfig fields", self.sensor)
        unknown = sorted(set(self.sensor) - set(_SENSOR_FIELDS))
        if unknown:
            raise ValueError(f"unknown scenario field(s) {[f'sensor.{u}' for u in unknown]}; valid fields of sensor: {sorted(_SENSOR_FIELDS)}")
        try:
            from_dict(SensorConfig, self.sensor)
        except ValueError as e:
            raise ValueError(f"scenario field sensor: {e}") from None
        object.__setattr__(self, "sensor", dict(self.sensor))
        _num("avoid_margin_m", self.avoid_margin_m, 0.0, 0.05)
        _num("base_keepout_m", self.base_keepout_m, 0.0, 0.1)
        m = self.max_retries
        if isinstance(m, bool) or not isinstance(m, int) or not 1 <= m <= MAX_RETRIES_LIMIT:
            _fail("max_retries", f"must be an int in [1, {MAX_RETRIES_LIMIT}] (a scenario that needs more draws per episode is "
                  "all but impossible: widen its ranges instead)", m)
        lo = self.obstacles.initial_clearance_m[0]
        if lo < self.avoid_margin_m and self.obstacles.count[1] > 0:
            _fail("obstacles.initial_clearance_m", "min must be >= avoid_margin_m (the initial body must be clear)", self.obstacles.initial_clearance_m)

    # -- construction ----------------------------------------------------------------------------
    @classmethod
    def from_dict(cls, values: Mapping[str, Any]) -> "Scenario":
        """Build from a (YAML) mapping; unknown keys raise a ValueError naming them."""
        return _build(cls, "scenario", values)

    def to_dict(self) -> Dict[str, Any]:
        """Plain nested dict (round-trips through :meth:`from_dict`)."""
        d = dataclasses.asdict(self)
        d["sensor"] = dict(self.sensor)
        return d

    def with_overrides(self, overrides: Mapping[str, Any]) -> "Scenario":
        """A new scenario with nested ``overrides`` merged in, e.g. ``{"obstacles": {"speed_m_s": [0.06, 0.06]}}``
        or dotted keys ``{"obstacles.speed_m_s": [0.06, 0.06]}``; re-validated."""
        d = self.to_dict()
        for key, val in dict(overrides).items():
            parts = str(key).split(".")
            tgt = d
            for p in parts[:-1]:
                if not isinstance(tgt.get(p), dict):
                    raise ValueError(f"unknown scenario field {key!r}: {p!r} is not a section; sections: {sorted(k for k, v in d.items() if isinstance(v, dict))}")
                tgt = tgt[p]
            if isinstance(val, Mapping) and isinstance(tgt.get(parts[-1]), dict):
                tgt[parts[-1]] = _deep_merge(tgt[parts[-1]], val)
            else:
                tgt[parts[-1]] = copy.deepcopy(val)
        return Scenario.from_dict(d)


def _deep_merge(base: Dict[str, Any], new: Mapping[str, Any]) -> Dict[str, Any]:
    out = dict(base)
    for k, v in new.items():
        out[k] = _deep_merge(out[k], v) if isinstance(v, Mapping) and isinstance(out.get(k), dict) else copy.deepcopy(v)
    return out


def load_scenario(name_or_path: Union[str, FsPath], overrides: Optional[Mapping[str, Any]] = None) -> Scenario:
    """Load a bundled scenario by name (one of :data:`SCENARIOS`) or a YAML file by path."""
    s = str(name_or_path)
    if s in SCENARIOS:
        path = SCENARIO_DIR / f"{s}.yaml"
    elif s.endswith((".yaml", ".yml")) and FsPath(s).is_file():
        path = FsPath(s)
    else:
        raise ValueError(f"unknown scenario {s!r}; valid names: {list(SCENARIOS)} (or a path to a .yaml file)")
    data = read_yaml(path, "scenario file")
    if not isinstance(data, Mapping):
        raise ValueError(f"scenario file {path} must hold a mapping, got {type(data).__name__}")
    sc = Scenario.from_dict(data)
    return sc.with_overrides(overrides) if overrides else sc


def resolve_sensor(scenario: Scenario, overrides: Optional[Mapping[str, Any]] = None, base: Optional[SensorConfig] = None) -> SensorConfig:
    """SensorConfig with precedence ``base`` (default ``SensorConfig()``) < ``scenario.sensor`` < ``overrides``
    (explicit env kwargs)."""
    values = dataclasses.asdict(base or SensorConfig())
    values.update(scenario.sensor)
    values.update(dict(overrides or {}))
    return from_dict(SensorConfig, values)


# --------------------------------------------------------------------------------------------------
# Episode
# --------------------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True, eq=False)
class EpisodeSpec:
    """Everything random in one episode (docs/architecture.md). float64 unless noted; T steps, K slots."""

    q_true0: np.ndarray  # (3,) m
    q_hat0: np.ndarray  # (3,) m
    goal: np.ndarray  # (3,) m
    obstacle_radius: np.ndarray  # (K,) m, 0 where absent
    obstacle_present: np.ndarray  # (K,) bool
    obstacle_pos: np.ndarray  # (T+1, K, 3) m
    obstacle_vel: np.ndarray  # (T+1, K, 3) m/s
    tip_noise: np.ndarray  # (T, 3) m, steps 1..T
    reading_missing: np.ndarray  # (T,) bool, steps 1..T
    obstacle_pos_noise: np.ndarray  # (T+1, K, 3) m
    obstacle_vel_noise: np.ndarray  # (T+1, K, 3) m/s
    true_tendon_distance_m: float
    true_length_scale: float
    #: (3,) m, the avoidability certificate (:func:`avoidance_certificate`): moving each tendon
    #: towards it at the motor limit, then holding it, keeps the whole true body clear of every sphere
    #: for the whole episode. None for hand-made specs.
    certificate_q: Optional[np.ndarray] = None


def true_position(q: np.ndarray, xi: Any, d_true: float, length_scale: float) -> np.ndarray:
    """True backbone points (m): ``kinematics.position(length_scale * q, xi, d_true)``.

    Scaling all tendons leaves curvature and bending plane unchanged and scales the arc length, so
    this is the arm of the model with ``d = d_true`` and ``s = length_scale * mean(q)``.
    """
    return kinematics.position(np.asarray(q) * length_scale, xi, d_true)


def _body(q: np.ndarray, d_true: float, scale: float, n: int = N_BODY_POINTS) -> np.ndarray:
    """Dense backbone polylines (C, n, 3) of configurations q (C, 3)."""
    return true_position(np.asarray(q)[:, None, :], np.linspace(0.0, 1.0, n), d_true, scale)


def _clearance(bodies: np.ndarray, pos: np.ndarray, radius: np.ndarray, body_radius: float) -> np.ndarray:
    """Clearance (m), (C, N) for bodies (C, M, 3) and obstacle centres pos (N, 3) with radii (N,)."""
    return polyline_distance(bodies, pos) - radius[None, :] - body_radius


_GRID_CACHE: Dict[Tuple[float, float, int], np.ndarray] = {}


def _candidates(arm: ArmConfig, n_samples: int) -> np.ndarray:
    """A fixed tendon grid (deterministic, independent of any rng), n_per_axis = round(cbrt(n))."""
    k = max(2, int(round(n_samples ** (1.0 / 3.0))))
    key = (arm.tendon_min_m, arm.tendon_max_m, k)
    if key not in _GRID_CACHE:
        g = np.linspace(arm.tendon_min_m, arm.tendon_max_m, k)
        _GRID_CACHE[key] = np.stack(np.meshgrid(g, g, g, indexing="ij"), axis=-1).reshape(-1, 3)
    return _GRID_CACHE[key]


def move_and_hold(q0: np.ndarray, q_target: np.ndarray, arm: ArmConfig, T: int) -> np.ndarray:
    """Tendon lengths (T+1, 3) at steps 0..T when every tendon moves from ``q0`` towards ``q_target``
    at the motor limit (``max_tendon_speed_m_s * dt_s`` per step) and then holds it: the trajectory of
    an avoidability certificate."""
    dq = np.asarray(q_target, dtype=np.float64) - np.asarray(q0, dtype=np.float64)
    lim = (arm.max_tendon_speed_m_s * arm.dt_s) * np.arange(T + 1, dtype=np.float64)[:, None]
    return np.asarray(q0, dtype=np.float64) + np.clip(dq, -lim, lim)


def _arrival_step(dq_max: float, vstep: float) -> int:
    """First step at which a move of ``dq_max`` (m, the largest tendon change) at ``vstep`` m per step
    has arrived (the compiled search computes it with the same operations)."""
    return int(math.ceil(dq_max / vstep))


def _certificate_reference(
    spec: EpisodeSpec, arm: ArmConfig, n_samples: int = 125, margin_m: float = 0.003, spacing_m: float = 0.002
) -> Optional[np.ndarray]:
    """The avoidability certificate of ``spec``: the first candidate target (``q_true0`` itself, i.e.
    stay put, then a fixed grid of ~``n_samples`` configurations within the tendon limits) whose
    :func:`move_and_hold` trajectory keeps the whole TRUE body (polyline of backbone points,
    ``arm.body_radius_m``) at least ``margin_m`` (m) from every present obstacle at every step 0..T;
    None if there is none.

    While moving (steps before arrival) every step is checked. While holding, steps are checked with a
    stride keeping checked centres <= ``spacing_m`` apart and the margin raised by half that spacing:
    clearance is 1-Lipschitz in the centre, so this guarantees the margin at every step (conservative:
    may only reject more). A move-and-hold witness is sufficient, not necessary: a cleverer trajectory
    may avoid more.
    """
    present = np.asarray(spec.obstacle_present, dtype=bool)
    q0 = np.asarray(spec.q_true0, dtype=np.float64)
    if not present.any():
        return q0.copy()
    pos_all = spec.obstacle_pos[:, present, :]
    n = pos_all.shape[0]
    rad = spec.obstacle_radius[present]
    step = np.linalg.norm(np.diff(pos_all, axis=0), axis=-1).max() if n > 1 else 0.0
    stride = max(1, int(spacing_m // step)) if step > 0 else n
    idx = np.unique(np.r_[np.arange(0, n, stride), n - 1])
    margin_hold = margin_m + 0.5 * step * stride if stride > 1 else margin_m
    d, s = spec.true_tendon_distance_m, spec.true_length_scale
    vstep = arm.max_tendon_speed_m_s * arm.dt_s
    cands = np.vstack([q0[None, :], _candidates(arm, n_samples)])
    bodies = _body(cands, d, s, N_AVOID_POINTS)
    for c in range(cands.shape[0]):
        dq = cands[c] - q0
        n_arr = _arrival_step(float(np.max(np.abs(dq))), vstep)
        held = idx[idx >= n_arr - stride]
        if held.size:
            dist = polyline_distance(bodies[c : c + 1], pos_all[held].reshape(-1, 3))[0]
            if np.any(dist < np.tile(rad, held.size) + arm.body_radius_m + margin_hold):
                continue
        n_move = min(n_arr, n)  # steps 0..n_move-1 are spent moving (all of them in a short episode)
        if n_move > 0:
            moving = _body(move_and_hold(q0, cands[c], arm, n_move - 1), d, s, N_AVOID_POINTS)
            dist = np.stack([polyline_distance(moving[t : t + 1], pos_all[t])[0] for t in range(n_move)])
            if np.any(dist < rad[None, :] + arm.body_radius_m + margin_m):
                continue
        return cands[c].copy()
    return None


def avoidance_certificate(
    spec: EpisodeSpec, arm: ArmConfig, n_samples: int = 125, margin_m: float = 0.003, spacing_m: float = 0.002
) -> Optional[np.ndarray]:
    fast = _certificate_fast(spec, arm, margin_m, n_samples, spacing_m)
    if fast is _UNDECIDED_CERT:
        return _certificate_reference(spec, arm, n_samples, margin_m, spacing_m)
    return fast


avoidance_certificate.__doc__ = (_certificate_reference.__doc__ or "") + """
    Evaluated with compiled kernels; a value within 1e-10 m of a threshold falls back to the plain
    numpy reference, so the answer is the reference's exactly.
    """


def is_avoidable(
    spec: EpisodeSpec, arm: ArmConfig, n_samples: int = 125, margin_m: float = 0.003, spacing_m: float = 0.002
) -> bool:
    """True if ``spec`` has an avoidability certificate (:func:`avoidance_certificate`)."""
    return avoidance_certificate(spec, arm, n_samples, margin_m, spacing_m) is not None


def _uniform(rng: np.random.Generator, r: Tuple[float, float], size: Any = None) -> Any:
    return rng.uniform(r[0], r[1], size)


def _sample_once(
    rng: np.random.Generator, sc: Scenario, arm: ArmConfig, sensor: SensorConfig, T: int, K: int
) -> Tuple[EpisodeSpec, Dict[str, Any]]:
    """One draw (always the same sequence of rng calls for a given scenario). Returns (spec, extras)."""
    lo, hi = arm.tendon_min_m, arm.tendon_max_m
    mm = sc.mismatch
    d_true = arm.tendon_distance_m * float(_uniform(rng, mm.tendon_distance_scale))
    scale = float(_uniform(rng, mm.length_scale))

    st = sc.start
    if st.mode == "fixed":
        q0 = np.asarray(st.q_m) + rng.uniform(-st.jitter_m, st.jitter_m, 3)
    else:
        q0 = rng.uniform(lo + st.limit_margin_m, hi - st.limit_margin_m, 3)
    q0 = np.clip(q0, lo, hi)
    tip0 = true_position(q0, 1.0, d_true, scale)

    gs = sc.goal
    if gs.mode == "fixed":
        qg = np.clip(np.asarray(gs.q_m) + rng.uniform(-gs.jitter_m, gs.jitter_m, 3), lo, hi)
    else:
        # Redraw (bounded) until the goal is far enough from the start tip; 64 draws always consumed.
        qgs = rng.uniform(lo, hi, (64, 3))
        ok = np.linalg.norm(true_position(qgs, 1.0, d_true, scale) - tip0, axis=1) >= gs.min_distance_m
        qg = qgs[int(np.argmax(ok))]
    goal = true_position(qg, 1.0, d_true, scale)

    es = sc.estimate
    sign = rng.choice([-1.0, 1.0], 3)
    off = _uniform(rng, es.offset_m, 3)
    qr = rng.uniform(lo, hi, 3)
    q_hat0 = {"random": qr, "true": q0.copy(), "offset": np.clip(q0 + sign * off, lo, hi)}[es.mode]

    ob = sc.obstacles
    n_obs = int(rng.integers(ob.count[0], ob.count[1] + 1))
    radius = np.zeros(K)
    present = np.zeros(K, dtype=bool)
    pos = np.tile(PARKED_POSITION_M, (T + 1, K, 1))
    vel = np.zeros((T + 1, K, 3))
    bad_bounce = False
    for k in range(K):
        # Draw every slot's parameters even when unused, so the rng stream does not depend on n_obs.
        lam, xi = _uniform(rng, ob.ref_lambda), _uniform(rng, ob.ref_xi)
        psi = rng.uniform(0.0, 2.0 * np.pi)
        elev = _uniform(rng, ob.elevation_rad) * rng.choice([-1.0, 1.0])
        side = rng.choice([-1.0, 1.0])
        offset, speed = _uniform(rng, ob.offset_m), _uniform(rng, ob.speed_m_s)
        tc, r = _uniform(rng, ob.crossing_time_s), _uniform(rng, ob.radius_m)
        bounce = rng.random() < ob.bounce_prob
        if k >= n_obs:
            continue
        ref = true_position((1.0 - lam) * q0 + lam * qg, xi, d_true, scale)
        direction = np.array([np.cos(elev) * np.cos(psi), np.cos(elev) * np.sin(psi), np.sin(elev)])
        normal = side * np.array([-np.sin(psi), np.cos(psi), 0.0])
        closest = ref + offset * normal
        start = closest - direction * speed * tc
        v = direction * speed
        if bounce:
            blo, bhi = np.asarray(ob.box_min_m) + r, np.asarray(ob.box_max_m) - r
            if np.any(start < blo) or np.any(start > bhi):
                bad_bounce = True
                continue
            path: Any = BouncePath(start, v, ob.box_min_m, ob.box_max_m)
        else:
            path = LinearPath(start, v)
        pos[:, k], vel[:, k] = trajectory(path, r, T, arm.dt_s)
        radius[k], present[k] = r, True

    tip_noise = rng.standard_normal((T, 3)) * sensor.tip_noise_std_m
    missing = rng.random(T) < sensor.missing_reading_prob
    pn = rng.standard_normal((T + 1, K, 3)) * sensor.obstacle_position_noise_std_m
    vn = rng.standard_normal((T + 1, K, 3)) * sensor.obstacle_velocity_noise_std_m_s
    pn[:, ~present] = 0.0
    vn[:, ~present] = 0.0
    spec = EpisodeSpec(
        q_true0=q0, q_hat0=q_hat0, goal=goal, obstacle_radius=radius, obstacle_present=present,
        obstacle_pos=pos, obstacle_vel=vel, tip_noise=tip_noise, reading_missing=missing,
        obstacle_pos_noise=pn, obstacle_vel_noise=vn, true_tendon_distance_m=float(d_true), true_length_scale=scale,
    )
    return spec, {"q_goal": qg, "bad_bounce": bad_bounce}


def _reject_reason(spec: EpisodeSpec, sc: Scenario, arm: ArmConfig, extras: Dict[str, Any]) -> Optional[str]:
    """Why a draw is rejected (None = accepted; then ``extras["certificate_q"]`` is its certificate)."""
    if extras["bad_bounce"]:
        return "bounce_start_outside_box"
    p = spec.obstacle_present
    if not p.any():
        extras["certificate_q"] = spec.q_true0.copy()
        return None
    rad = spec.obstacle_radius[p]
    body0 = _body(spec.q_true0[None], spec.true_tendon_distance_m, spec.true_length_scale)
    c0 = _clearance(body0, spec.obstacle_pos[0, p], rad, arm.body_radius_m)[0]
    lo, hi = sc.obstacles.initial_clearance_m
    if np.any(c0 < lo) or (hi is not None and np.any(c0 > hi)):
        return "initial_clearance"
    column = np.array([[[0.0, 0.0, 0.0], [0.0, 0.0, sc.base_keepout_m + 1e-12]]])
    allpos = spec.obstacle_pos[:, p].reshape(-1, 3)
    allrad = np.tile(rad, spec.obstacle_pos.shape[0])
    if np.any(_clearance(column, allpos, allrad, arm.body_radius_m) < sc.avoid_margin_m):
        return "base_keepout"
    cert = _certificate_reference(spec, arm, margin_m=sc.avoid_margin_m)
    if cert is None:
        return "not_avoidable"
    extras["certificate_q"] = cert
    return None


# --------------------------------------------------------------------------------------------------
# Fast path of sample_episode (same results as _sample_once + _reject_reason; see the note at the top)
# --------------------------------------------------------------------------------------------------
_SQRT3 = float(np.sqrt(3.0))
_TWO_PI = 2.0 * np.pi


@njit(cache=True, fastmath=False, nogil=True)
def _true_points_nb(q, xi, d, scale, out):
    """``out[c, m] = kinematics.position(scale * q[c], xi[m], d)`` (to ~1e-16 m; for decisions only)."""
    for c in range(q.shape[0]):
        l1, l2, l3 = q[c, 0] * scale, q[c, 1] * scale, q[c, 2] * scale
        lp = l1 + l2 + l3
        u = _SQRT3 * (l2 - l3) / (d * lp)
        v = (l2 + l3 - 2.0 * l1) / (d * lp)
        k2 = u * u + v * v
        for m in range(xi.shape[0]):
            L = xi[m] * lp / 3.0
            w = k2 * L * L
            if w < 1e-2:
                g1 = 0.5 - w / 24.0 + w * w / 720.0 - w * w * w / 40320.0
                g2 = 1.0 - w / 6.0 + w * w / 120.0 - w * w * w / 5040.0
            else:
                th = math.sqrt(w)
                y1 = np.pi * (th / (2.0 * np.pi))
                s1 = math.sin(y1) / y1
                g1 = 0.5 * s1 * s1
                y2 = np.pi * (th / np.pi)
                g2 = math.sin(y2) / y2
            lat = L * L * g1
            out[c, m, 0] = u * lat
            out[c, m, 1] = v * lat
            out[c, m, 2] = L * g2


@njit(cache=True, fastmath=False, nogil=True)
def _clearance_check_nb(points, centres, offsets, lo, hi, guard):
    """Decision ``any(dist(points[0], centres[n]) - offsets[n] < lo or > hi)`` for one polyline:
    1 = surely yes, -1 = surely no, 0 = undecided (no sure 'yes' and some value within ``guard`` of
    a bound)."""
    undecided = False
    for n in range(centres.shape[0]):
        c = math.sqrt(polyline_dist2_point(points, 0, centres[n, 0], centres[n, 1], centres[n, 2])) - offsets[n]
        if c < lo - guard or c > hi + guard:
            return 1
        if c < lo + guard or c > hi - guard:
            undecided = True
    return 0 if undecided else -1


@njit(cache=True, fastmath=False, nogil=True)
def _spheres_nb(points):
    """Bounding spheres (C, 4) = (centre xyz, radius) of the polylines ``points`` (C, M, 3)."""
    C, M = points.shape[0], points.shape[1]
    out = np.empty((C, 4))
    for c in range(C):
        ox, oy, oz = 0.0, 0.0, 0.0
        for m in range(M):
            ox += points[c, m, 0]
            oy += points[c, m, 1]
            oz += points[c, m, 2]
        ox, oy, oz = ox / M, oy / M, oz / M
        r2 = 0.0
        for m in range(M):
            dx, dy, dz = points[c, m, 0] - ox, points[c, m, 1] - oy, points[c, m, 2] - oz
            r2 = max(r2, dx * dx + dy * dy + dz * dz)
        out[c, 0], out[c, 1], out[c, 2], out[c, 3] = ox, oy, oz, math.sqrt(r2)
    return out


@njit(cache=True, fastmath=False, nogil=True)
def _body_of_nb(q0, d, scale, xi):
    """The true body (1, len(xi), 3) of the one configuration q0 (:func:`_true_points_nb`)."""
    body = np.empty((1, xi.shape[0], 3))
    _true_points_nb(q0.reshape(1, 3), xi, d, scale, body)
    return body


@njit(cache=True, fastmath=False, nogil=True)
def _initial_check_nb(q0, d, scale, xi, centres, offsets, lo, hi, guard):
    """_clearance_check_nb on the true body of q0 at backbone points xi."""
    return _clearance_check_nb(_body_of_nb(q0, d, scale, xi), centres, offsets, lo, hi, guard)


@njit(cache=True, fastmath=False, nogil=True)
def _keepout_check_nb(pos, present, radius, top, body_radius, margin, guard):
    """Does some present obstacle, at some step, have clearance (centre distance to the segment
    (0,0,0)-(0,0,top), minus radius, minus body_radius) < margin? 1 / -1 / 0 as _clearance_check_nb."""
    column = np.zeros((1, 2, 3))
    column[0, 1, 2] = top
    undecided = False
    for k in range(pos.shape[1]):
        if not present[k]:
            continue
        off = radius[k] + body_radius
        for i in range(pos.shape[0]):
            c = math.sqrt(polyline_dist2_point(column, 0, pos[i, k, 0], pos[i, k, 1], pos[i, k, 2])) - off
            if c < margin - guard:
                return 1
            if c < margin + guard:
                undecided = True
    return 0 if undecided else -1


@njit(cache=True, fastmath=False, nogil=True)
def _polyline_check_nb(points, c, sphere, px, py, pz, t, guard):
    """Is centre p at least ``t`` from polyline ``points[c]`` (bounding sphere ``sphere`` = centre xyz,
    radius)? 1 = surely, -1 = surely not, 0 = within ``guard`` of ``t``. A centre at least
    ``t + 2 guard`` outside the bounding sphere is surely clear of every segment."""
    ex, ey, ez = px - sphere[0], py - sphere[1], pz - sphere[2]
    far = sphere[3] + t + 2.0 * guard
    if ex * ex + ey * ey + ez * ez >= far * far:
        return 1
    d2 = polyline_dist2_point(points, c, px, py, pz)
    if t > guard and d2 < (t - guard) * (t - guard):  # (a guard beyond t decides nothing surely)
        return -1
    if d2 < (t + guard) * (t + guard):
        return 0
    return 1


@njit(cache=True, fastmath=False, nogil=True)
def _certify_nb(obs_pos, present, radius, stride, margin_hold, margin, q0, grid, d, scale, xi, grid_bodies, grid_spheres,
                s_max, body_radius, vstep, guard):
    """:func:`_certificate_reference` after its stride/margin computation, compiled: returns
    ``(status, c)`` with status 1 = candidate ``c`` (0 = q0, else grid row c - 1) is the first whose
    move-and-hold trajectory is clear, -1 = none is, 0 = undecided (a value within ``guard`` of its
    threshold before the first sure answer: the reference must judge).

    Speed-ups that do not change the answer: held-phase centres farther from the base than any body
    point can reach are dropped; a centre well outside a polyline's bounding sphere is clear."""
    n, K = obs_pos.shape[0], obs_pos.shape[1]
    cut = s_max + body_radius + margin_hold
    n_idx = (n + stride - 1) // stride
    last_extra = (n_idx - 1) * stride != n - 1
    m_max = (n_idx + 1) * K
    centres = np.empty((m_max, 3))
    thr = np.empty(m_max)
    when = np.empty(m_max, dtype=np.int64)
    m = 0
    for j in range(n_idx + 1):
        if j < n_idx:
            i = j * stride
        elif last_extra:
            i = n - 1
        else:
            break
        for k in range(K):
            if present[k]:
                px, py, pz = obs_pos[i, k, 0], obs_pos[i, k, 1], obs_pos[i, k, 2]
                e = math.sqrt(px * px + py * py + pz * pz) - radius[k]
                if e < cut + guard:  # keep what may be near (the cut only saves work; it is no threshold)
                    centres[m, 0], centres[m, 1], centres[m, 2] = px, py, pz
                    thr[m] = radius[k] + body_radius + margin_hold
                    when[m] = i
                    m += 1
    q0 = q0.copy()  # one array layout for the candidate targets below
    body0 = _body_of_nb(q0, d, scale, xi)
    sphere0 = _spheres_nb(body0)
    moving = np.empty((1, xi.shape[0], 3))
    qt = np.empty((1, 3))
    msphere = np.empty(4)
    msphere[3] = np.inf  # no bounding sphere for the moving body: always measure
    C = grid.shape[0] + 1
    for c in range(C):
        if c == 0:
            pts, pc, sph, target = body0, 0, sphere0[0], q0
        else:
            pts, pc, sph, target = grid_bodies, c - 1, grid_spheres[c - 1], grid[c - 1]
        dq_max = 0.0
        for j in range(3):
            dq_max = max(dq_max, abs(target[j] - q0[j]))
        n_arr = int(math.ceil(dq_max / vstep))
        verdict = 1
        for r in range(m):  # holding the target
            if when[r] < n_arr - stride:
                continue
            verdict = min(verdict, _polyline_check_nb(pts, pc, sph, centres[r, 0], centres[r, 1], centres[r, 2], thr[r], guard))
            if verdict == -1:  # -1 (surely blocked) outranks 0 (undecided), which outranks 1 (surely clear)
                break
        if verdict == -1:
            continue
        for t in range(min(n_arr, n)):  # moving towards it, every step
            lim = vstep * t
            for j in range(3):
                qt[0, j] = q0[j] + min(max(target[j] - q0[j], -lim), lim)
            _true_points_nb(qt, xi, d, scale, moving)
            for k in range(K):
                if present[k]:
                    verdict = min(verdict, _polyline_check_nb(moving, 0, msphere, obs_pos[t, k, 0], obs_pos[t, k, 1], obs_pos[t, k, 2],
                                                              radius[k] + body_radius + margin, guard))
                    if verdict == -1:
                        break
            if verdict == -1:
                break
        if verdict == -1:
            continue
        return (1, c) if verdict == 1 else (0, -1)
    return -1, -1


@njit(cache=True, fastmath=False, nogil=True)
def _goal_ok_nb(q0, qgs, d, scale, min_dist, guard):
    """Index of the first goal configuration whose true tip is >= min_dist from q0's true tip (0 if
    none, as argmax of an all-False mask), or -1 if undecided within ``guard``."""
    xi = np.ones(1)
    t0 = np.empty((1, 1, 3))
    _true_points_nb(q0.reshape(1, 3), xi, d, scale, t0)
    tips = np.empty((qgs.shape[0], 1, 3))
    _true_points_nb(qgs, xi, d, scale, tips)
    for i in range(qgs.shape[0]):
        dx, dy, dz = tips[i, 0, 0] - t0[0, 0, 0], tips[i, 0, 1] - t0[0, 0, 1], tips[i, 0, 2] - t0[0, 0, 2]
        dist = math.sqrt(dx * dx + dy * dy + dz * dz)
        if abs(dist - min_dist) <= guard:
            return -1
        if dist >= min_dist:
            return i
    return 0


_XI_CACHE: Dict[int, np.ndarray] = {}
_BODY_CACHE: Dict[Tuple[float, ...], Tuple[np.ndarray, np.ndarray]] = {}


def _xi(n: int) -> np.ndarray:
    if n not in _XI_CACHE:
        _XI_CACHE[n] = np.linspace(0.0, 1.0, n)
    return _XI_CACHE[n]


def _grid_bodies(arm: ArmConfig, d_true: float, scale: float, n_samples: int = 125) -> Tuple[np.ndarray, np.ndarray]:
    """Approximate (decision-only) bodies (C, N_AVOID_POINTS, 3) of the fixed candidate grid and their
    bounding spheres (C, 4), cached
    per (d_true, scale, limits): constant for scenarios without model mismatch."""
    grid = _candidates(arm, n_samples)
    key = (d_true, scale, arm.tendon_min_m, arm.tendon_max_m, float(grid.shape[0]))
    b = _BODY_CACHE.get(key)
    if b is None:
        bodies = np.empty((grid.shape[0], N_AVOID_POINTS, 3))
        _true_points_nb(grid, _xi(N_AVOID_POINTS), d_true, scale, bodies)
        b = (bodies, _spheres_nb(bodies))
        if len(_BODY_CACHE) >= 16:  # mismatch scenarios draw a new (d_true, scale) every episode
            _BODY_CACHE.clear()
        _BODY_CACHE[key] = b
    return b


_UNDECIDED_CERT = object()  # _certificate_fast's "the reference must judge"


def _certify_spec(spec: EpisodeSpec, arm: ArmConfig, margin_m: float, n_samples: int, spacing_m: float) -> Tuple[int, int]:
    """:func:`_certify_nb` on an EpisodeSpec (its own true bodies)."""
    present = np.asarray(spec.obstacle_present, dtype=bool)
    pos = np.ascontiguousarray(spec.obstacle_pos, dtype=np.float64)
    stride, margin_hold = _stride_margin_nb(pos, present, spacing_m, margin_m)
    d, s = spec.true_tendon_distance_m, spec.true_length_scale
    return _certify_nb(
        pos, present, np.ascontiguousarray(spec.obstacle_radius, dtype=np.float64), stride, float(margin_hold), float(margin_m),
        np.ascontiguousarray(spec.q_true0, dtype=np.float64), np.ascontiguousarray(_candidates(arm, n_samples)), d, s,
        _xi(N_AVOID_POINTS), *_grid_bodies(arm, d, s, n_samples), max(arm.tendon_max_m, float(np.max(spec.q_true0))) * s, arm.body_radius_m,
        arm.max_tendon_speed_m_s * arm.dt_s, _GUARD_M,
    )


def _certificate_fast(spec: EpisodeSpec, arm: ArmConfig, margin_m: float, n_samples: int = 125, spacing_m: float = 0.002) -> Any:
    """:func:`avoidance_certificate` from compiled kernels; ``_UNDECIDED_CERT`` if undecided."""
    if not np.asarray(spec.obstacle_present, dtype=bool).any():
        return np.array(spec.q_true0, dtype=np.float64)
    status, c = _certify_spec(spec, arm, margin_m, n_samples, spacing_m)
    if status == 0:
        return _UNDECIDED_CERT
    if status == -1:
        return None
    return np.array(spec.q_true0, dtype=np.float64) if c == 0 else _candidates(arm, n_samples)[c - 1].copy()


# --------------------------------------------------------------------------------------------------
# The compiled sampler: _sample_once + _reject_reason as one numba kernel
# --------------------------------------------------------------------------------------------------
# numba's np.random.Generator methods (uniform, integers, random, standard_normal) are ports of
# numpy's and advance the same bit generator, so the kernel makes the reference's rng calls in the
# reference's order and gets the same numbers (tests/test_scenarios.py checks the methods and whole
# episodes). Stored values use the reference's operations in its order; sin/cos/sqrt/mod are libm's
# in both. One trap: numba folds ``pow(w, 2.0)`` into ``w * w``, numpy scalars call libm ``pow``
# (they differ in ~1e-3 of cases), so the exponents come from the parameter vector at run time.

# Indices of the scenario parameter vector (see EpisodeSampler._params).
(_SP_QLO, _SP_QHI, _SP_D, _SP_DS0, _SP_DS1, _SP_LS0, _SP_LS1, _SP_ST_FIXED, _SP_ST_Q, _SP_ST_JIT, _SP_ST_MARGIN,
 _SP_GO_FIXED, _SP_GO_Q, _SP_GO_JIT, _SP_GO_MIN, _SP_ES_MODE, _SP_ES_OFF0, _SP_ES_OFF1, _SP_N0, _SP_N1,
 _SP_LAM0, _SP_LAM1, _SP_XI0, _SP_XI1, _SP_EL0, _SP_EL1, _SP_OFF0, _SP_OFF1, _SP_SPD0, _SP_SPD1, _SP_TC0,
 _SP_TC1, _SP_R0, _SP_R1, _SP_BOUNCE, _SP_BOX_LO, _SP_BOX_HI, _SP_TIP_STD, _SP_MISS_P, _SP_OPOS_STD,
 _SP_OVEL_STD, _SP_IC_LO, _SP_IC_HI, _SP_KEEPOUT_TOP, _SP_BODY_R, _SP_MARGIN, _SP_RETRIES, _SP_GRID_D,
 _SP_GRID_S, _SP_SPACING, _SP_TWO, _SP_THREE, _SP_VSTEP) = (
    0, 1, 2, 3, 4, 5, 6, 7, 8, 11, 12, 13, 14, 17, 18, 19, 20, 21, 22, 23, 24, 25, 26, 27, 28, 29, 30, 31, 32,
    33, 34, 35, 36, 37, 38, 39, 42, 45, 46, 47, 48, 49, 50, 51, 52, 53, 54, 55, 56, 57, 58, 59, 60)
_N_SP = 61
_ESTIMATE_MODES = ("random", "true", "offset")
#: Rejection reasons, in the order of the kernel's counts.
#: Upper bound of ``max_retries``: about 0.05-0.5 ms a draw, so an impossible scenario fails within seconds.
MAX_RETRIES_LIMIT = 10_000
#: Draws per kernel call when ``max_retries`` is larger: between calls the sampler reports its progress.
_RETRY_CHUNK = 1_000
_PROGRESS_AFTER_S = 2.0

_REASONS = ("bounce_start_outside_box", "initial_clearance", "base_keepout", "not_avoidable")
#: Kernel status: accepted / a value within the guard of its threshold (the reference must judge) /
#: max_retries exhausted / a bouncing sphere larger than its box.
_OK, _UNDECIDED, _EXHAUSTED, _BOX_TOO_SMALL = 0, 1, 2, 3
#: Layout of the kernel's float output: q_true0, q_hat0, q_goal, goal (3 each), d_true, scale, then
#: radius (K), present (K, 0/1) and the certificate (3) at _F_RAD + 2 K.
_F_Q0, _F_QHAT0, _F_QGOAL, _F_GOAL, _F_D, _F_S, _F_RAD = 0, 3, 6, 9, 12, 13, 14


@njit(cache=True, fastmath=False, nogil=True)
def _position_exact_nb(l1, l2, l3, xi, d, two, three, out):
    """``kinematics.position((l1, l2, l3), xi, d)`` for one configuration and a scalar xi, with the same
    float operations as its numpy scalar path, so bit for bit; ``two, three`` = 2.0, 3.0 passed at run
    time (see the note above)."""
    lp = l1 + l2 + l3
    u = _SQRT3 * (l2 - l3) / (d * lp)
    v = (l2 + l3 - 2.0 * l1) / (d * lp)
    L = xi * lp / 3.0
    w = (u * u + v * v) * L * L
    if w < kinematics._SERIES_W:
        w2, w3 = math.pow(w, two), math.pow(w, three)
        g1 = 0.5 - w / 24.0 + w2 / 720.0 - w3 / 40320.0
        g2 = 1.0 - w / 6.0 + w2 / 120.0 - w3 / 5040.0
    else:
        ts = math.sqrt(w)
        y = np.pi * (ts / _TWO_PI)
        g1 = 0.5 * math.pow(math.sin(y) / y, two)
        y = np.pi * (ts / np.pi)
        g2 = math.sin(y) / y
    lat = L * L * g1
    out[0], out[1], out[2] = u * lat, v * lat, L * g2


@njit(cache=True, fastmath=False, nogil=True)
def _stride_margin_nb(pos, present, spacing, margin):
    """Stride and raised margin of :func:`_certificate_reference` (the same float operations: the
    norm as numpy's ``(x0^2 + x1^2) + x2^2``, ``//`` as numpy's floor_divide)."""
    n = pos.shape[0]
    step = 0.0
    for k in range(pos.shape[1]):
        if present[k]:
            for i in range(n - 1):
                dx, dy, dz = pos[i + 1, k, 0] - pos[i, k, 0], pos[i + 1, k, 1] - pos[i, k, 1], pos[i + 1, k, 2] - pos[i, k, 2]
                step = max(step, math.sqrt(dx * dx + dy * dy + dz * dz))
    stride = max(1, int(spacing // step)) if step > 0 else n
    return stride, (margin + 0.5 * step * stride if stride > 1 else margin)


@njit(cache=True, fastmath=False, nogil=True)
def _clip3(a, lo, hi, out):
    for j in range(3):
        out[j] = min(max(a[j], lo), hi)


@njit(cache=True, fastmath=False, nogil=True)
def _sign_of(i):
    """``rng.choice([-1.0, 1.0])`` given its draw ``i = rng.integers(0, 2)``."""
    return 1.0 if i == 1 else -1.0


@njit(cache=True, fastmath=False, nogil=True)
def _noise_fill(state_addr, buf, T, K, count_only):
    """:func:`cc_rl._pcg64.fill` in the reference's order of one candidate's noise: tip (T, 3)
    normals, T uniforms (missing readings), obstacle position then velocity (T+1, K, 3) normals, into
    ``buf`` (length 3 T + T + 6 (T+1) K; unused when ``count_only``)."""
    n_tip, n_obs = 3 * T, 3 * (T + 1) * K
    _pcg64.fill(state_addr, buf, n_tip, T, count_only)
    _pcg64.fill(state_addr, buf if count_only else buf[n_tip + T :], 2 * n_obs, 0, count_only)


@njit(cache=True, fastmath=False, nogil=True)
def _draw_noise(rng, native, state_addr, T, K):
    """One candidate's noise as the reference draws it (see :func:`_noise_fill`); ``native``: by
    :mod:`cc_rl._pcg64` from the PCG64 state at ``state_addr`` (the same numbers)."""
    if not native:
        return rng.standard_normal((T, 3)), rng.random(T), rng.standard_normal((T + 1, K, 3)), rng.standard_normal((T + 1, K, 3))
    n_tip, n_obs = 3 * T, 3 * (T + 1) * K
    buf = np.empty(n_tip + T + 2 * n_obs)
    _noise_fill(state_addr, buf, T, K, False)
    o = n_tip + T
    return (buf[:n_tip].reshape((T, 3)), buf[n_tip:o], buf[o : o + n_obs].reshape((T + 1, K, 3)),
            buf[o + n_obs :].reshape((T + 1, K, 3)))


@njit(cache=True, fastmath=False, nogil=True)
def _skip_noise(rng, native, state_addr, T, K):
    """Advance ``rng`` past one candidate's noise exactly as :func:`_draw_noise` would (natively: counted,
    not computed)."""
    if native:
        _noise_fill(state_addr, np.empty(0), T, K, True)
    else:
        _draw_noise(rng, False, state_addr, T, K)


@njit(cache=True, fastmath=False, nogil=True)
def sample_nb(rng, sp, T, K, grid, grid_bodies, grid_spheres, xi_body, xi_avoid, t, guard, native_next64):
    """Draw until accepted: the reference's rng calls and values (module note). Returns
    ``(status, f, pos, vel, tip_noise, reading_missing, pos_noise, vel_noise, counts)`` with ``f``
    laid out as _F_*, noises already scaled (absent slots zero), ``counts`` the rejections per
    _REASONS. On _UNDECIDED the rng is mid-draw: the caller restores it and runs the reference.
    ``native_next64``: :func:`cc_rl._pcg64.native_next64_address` (0 = numba's Generator methods only).

    A candidate's noise follows its obstacles in the stream, as in the reference, but is drawn after
    the decisions, which do not use it: a rejected candidate's is only skipped (the same stream)."""
    state_addr, next64 = _pcg64.bitgen_pointers(rng.bit_generator)
    native = native_next64 != 0 and next64 == native_next64
    lo, hi, two, three = sp[_SP_QLO], sp[_SP_QHI], sp[_SP_TWO], sp[_SP_THREE]
    f = np.zeros(_F_RAD + 2 * K + 3)
    cert = f[_F_RAD + 2 * K : _F_RAD + 2 * K + 3]
    q0, qg, qh, ref = f[_F_Q0 : _F_Q0 + 3], f[_F_QGOAL : _F_QGOAL + 3], f[_F_QHAT0 : _F_QHAT0 + 3], np.empty(3)
    radius, present = np.zeros(K), np.zeros(K, dtype=np.bool_)
    pos, vel = np.empty((T + 1, K, 3)), np.empty((T + 1, K, 3))
    counts = np.zeros(4, dtype=np.int64)
    bodies, spheres = grid_bodies, grid_spheres
    start, v = np.empty(3), np.empty(3)
    e1, e2, e3 = np.empty(0, dtype=np.bool_), np.empty((0, 3)), np.empty((0, K, 3))  # returned on failure
    for _ in range(int(sp[_SP_RETRIES])):
        d_true = sp[_SP_D] * rng.uniform(sp[_SP_DS0], sp[_SP_DS1])
        scale = rng.uniform(sp[_SP_LS0], sp[_SP_LS1])
        if sp[_SP_ST_FIXED] > 0.5:
            jit = sp[_SP_ST_JIT]
            u = rng.uniform(-jit, jit, 3)
            for j in range(3):
                u[j] = sp[_SP_ST_Q + j] + u[j]
        else:
            u = rng.uniform(lo + sp[_SP_ST_MARGIN], hi - sp[_SP_ST_MARGIN], 3)
        _clip3(u, lo, hi, q0)
        if sp[_SP_GO_FIXED] > 0.5:
            jit = sp[_SP_GO_JIT]
            u = rng.uniform(-jit, jit, 3)
            for j in range(3):
                u[j] = sp[_SP_GO_Q + j] + u[j]
            _clip3(u, lo, hi, qg)
        else:
            qgs = rng.uniform(lo, hi, (64, 3))
            gi = _goal_ok_nb(q0, qgs, d_true, scale, sp[_SP_GO_MIN], guard)
            if gi < 0:
                return _UNDECIDED, f, pos, vel, e2, e1, e3, e3, counts
            qg[:] = qgs[gi]
        sign = rng.integers(0, 2, 3)
        off = rng.uniform(sp[_SP_ES_OFF0], sp[_SP_ES_OFF1], 3)
        qr = rng.uniform(lo, hi, 3)
        mode = int(sp[_SP_ES_MODE])
        if mode == 0:
            qh[:] = qr
        elif mode == 1:
            qh[:] = q0
        else:
            for j in range(3):
                u[j] = q0[j] + _sign_of(sign[j]) * off[j]
            _clip3(u, lo, hi, qh)

        n_obs = rng.integers(int(sp[_SP_N0]), int(sp[_SP_N1]) + 1)
        radius[:] = 0.0
        present[:] = False
        pos[:, :, 0], pos[:, :, 1], pos[:, :, 2] = PARKED_POSITION_M[0], PARKED_POSITION_M[1], PARKED_POSITION_M[2]
        vel[:] = 0.0
        bad_bounce = False
        for k in range(K):
            lam, xi = rng.uniform(sp[_SP_LAM0], sp[_SP_LAM1]), rng.uniform(sp[_SP_XI0], sp[_SP_XI1])
            psi = rng.uniform(0.0, _TWO_PI)
            elev = rng.uniform(sp[_SP_EL0], sp[_SP_EL1]) * _sign_of(rng.integers(0, 2))
            side = _sign_of(rng.integers(0, 2))
            offset, speed = rng.uniform(sp[_SP_OFF0], sp[_SP_OFF1]), rng.uniform(sp[_SP_SPD0], sp[_SP_SPD1])
            tc, r = rng.uniform(sp[_SP_TC0], sp[_SP_TC1]), rng.uniform(sp[_SP_R0], sp[_SP_R1])
            bounce = rng.random() < sp[_SP_BOUNCE]
            if k >= n_obs:
                continue
            _position_exact_nb(((1.0 - lam) * q0[0] + lam * qg[0]) * scale, ((1.0 - lam) * q0[1] + lam * qg[1]) * scale,
                               ((1.0 - lam) * q0[2] + lam * qg[2]) * scale, xi, d_true, two, three, ref)
            ce, cp, sps = math.cos(elev), math.cos(psi), math.sin(psi)
            direction = (ce * cp, ce * sps, math.sin(elev))
            normal = (side * -sps, side * cp, side * 0.0)
            for j in range(3):
                start[j] = (ref[j] + offset * normal[j]) - direction[j] * speed * tc
                v[j] = direction[j] * speed
            if bounce:
                outside = False
                for j in range(3):
                    blo, bhi = sp[_SP_BOX_LO + j] + r, sp[_SP_BOX_HI + j] - r
                    outside = outside or start[j] < blo or start[j] > bhi
                if outside:
                    bad_bounce = True
                    continue
                for j in range(3):
                    blo, bhi = sp[_SP_BOX_LO + j] + r, sp[_SP_BOX_HI + j] - r
                    if bhi <= blo:
                        return _BOX_TOO_SMALL, f, pos, vel, e2, e1, e3, e3, counts
                    W = bhi - blo
                    for i in range(T + 1):
                        m = np.mod(start[j] - blo + t[i] * v[j], 2.0 * W)
                        pos[i, k, j] = blo + W - abs(m - W)
                        vel[i, k, j] = (1.0 if m < W else -1.0) * v[j]
            else:
                for i in range(T + 1):
                    for j in range(3):
                        pos[i, k, j] = start[j] + t[i] * v[j]
                        vel[i, k, j] = v[j]
            radius[k], present[k] = r, True
        # _reject_reason, from compiled decisions (each 1 = surely yes, -1 = surely no, 0 = undecided)
        reason = -1
        n_present = 0
        for k in range(K):
            n_present += present[k]
        if bad_bounce:
            reason = 0
        elif n_present == 0:
            cert[:] = q0
        else:
            centres, offsets = np.empty((n_present, 3)), np.empty(n_present)
            m = 0
            for k in range(K):
                if present[k]:
                    centres[m] = pos[0, k]
                    offsets[m] = radius[k] + sp[_SP_BODY_R]
                    m += 1
            dec = _initial_check_nb(q0, d_true, scale, xi_body, centres, offsets, sp[_SP_IC_LO], sp[_SP_IC_HI], guard)
            if dec == 1:
                reason = 1
            elif dec == -1:
                dec = _keepout_check_nb(pos, present, radius, sp[_SP_KEEPOUT_TOP], sp[_SP_BODY_R], sp[_SP_MARGIN], guard)
                if dec == 1:
                    reason = 2
                elif dec == -1:
                    stride, margin = _stride_margin_nb(pos, present, sp[_SP_SPACING], sp[_SP_MARGIN])
                    if d_true != sp[_SP_GRID_D] or scale != sp[_SP_GRID_S]:  # mismatch: this draw's own bodies
                        bodies = np.empty(grid_bodies.shape)
                        _true_points_nb(grid, xi_avoid, d_true, scale, bodies)
                        spheres = _spheres_nb(bodies)
                    else:
                        bodies, spheres = grid_bodies, grid_spheres
                    dec, ci = _certify_nb(pos, present, radius, stride, margin, sp[_SP_MARGIN], q0, grid, d_true, scale,
                                          xi_avoid, bodies, spheres, sp[_SP_QHI] * scale, sp[_SP_BODY_R], sp[_SP_VSTEP], guard)
                    if dec == -1:
                        reason = 3
                    elif dec == 1 and ci == 0:
                        cert[:] = q0
                    elif dec == 1:
                        cert[:] = grid[ci - 1]
            if dec == 0:
                return _UNDECIDED, f, pos, vel, e2, e1, e3, e3, counts
        if reason >= 0:
            counts[reason] += 1
            _skip_noise(rng, native, state_addr, T, K)
            continue

        # accepted: its noise, _finish's scaling and the goal point
        tip_noise, missing_draw, pos_noise, vel_noise = _draw_noise(rng, native, state_addr, T, K)
        tip_noise *= sp[_SP_TIP_STD]
        missing = missing_draw < sp[_SP_MISS_P]
        for i in range(T + 1):
            for k in range(K):
                for j in range(3):
                    if present[k]:
                        pos_noise[i, k, j] *= sp[_SP_OPOS_STD]
                        vel_noise[i, k, j] *= sp[_SP_OVEL_STD]
                    else:
                        pos_noise[i, k, j] = 0.0
                        vel_noise[i, k, j] = 0.0
        _position_exact_nb(qg[0] * scale, qg[1] * scale, qg[2] * scale, 1.0, d_true, two, three, f[_F_GOAL : _F_GOAL + 3])
        f[_F_D], f[_F_S] = d_true, scale
        f[_F_RAD : _F_RAD + K] = radius
        for k in range(K):
            f[_F_RAD + K + k] = 1.0 if present[k] else 0.0
        return _OK, f, pos, vel, tip_noise, missing, pos_noise, vel_noise, counts
    return _EXHAUSTED, f, pos, vel, e2, e1, e3, e3, counts


class EpisodeSampler:
    """One scenario compiled for the sampling kernel, for fixed arm, sensor, T and K.

    ``sample(rng)`` is :func:`sample_episode` (same episode, same rng state afterwards) without the
    per-call set-up; :meth:`draw` gives the kernel's raw arrays (what BatchSim loads directly)."""

    def __init__(self, scenario: Scenario, arm: ArmConfig, sensor: Optional[SensorConfig], max_steps: int, max_obstacles: int = 3) -> None:
        sensor = _check_sampler_args(scenario, arm, sensor, max_steps, max_obstacles)
        self.scenario, self.arm, self.sensor = scenario, arm, sensor
        self.T, self.K = int(max_steps), int(max_obstacles)
        self.params = self._params()
        self.grid = np.ascontiguousarray(_candidates(arm, 125))
        self.grid_bodies, self.grid_spheres = _grid_bodies(arm, arm.tendon_distance_m, 1.0)
        self.xi_body, self.xi_avoid = _xi(N_BODY_POINTS), _xi(N_AVOID_POINTS)
        self.t = np.arange(self.T + 1, dtype=np.float64) * arm.dt_s
        self.native_next64 = _pcg64.native_next64_address()  # 0: numba's own (same numbers, slower)

    def _params(self) -> np.ndarray:
        sc, arm, sensor = self.scenario, self.arm, self.sensor
        sp = np.zeros(_N_SP)
        st, gs, es, ob, mm = sc.start, sc.goal, sc.estimate, sc.obstacles, sc.mismatch
        sp[_SP_QLO], sp[_SP_QHI], sp[_SP_D] = arm.tendon_min_m, arm.tendon_max_m, arm.tendon_distance_m
        sp[_SP_DS0], sp[_SP_DS1] = mm.tendon_distance_scale
        sp[_SP_LS0], sp[_SP_LS1] = mm.length_scale
        sp[_SP_ST_FIXED], sp[_SP_ST_JIT], sp[_SP_ST_MARGIN] = st.mode == "fixed", st.jitter_m, st.limit_margin_m
        if st.mode == "fixed":
            sp[_SP_ST_Q : _SP_ST_Q + 3] = st.q_m
        sp[_SP_GO_FIXED], sp[_SP_GO_JIT], sp[_SP_GO_MIN] = gs.mode == "fixed", gs.jitter_m, gs.min_distance_m
        if gs.mode == "fixed":
            sp[_SP_GO_Q : _SP_GO_Q + 3] = gs.q_m
        sp[_SP_ES_MODE] = _ESTIMATE_MODES.index(es.mode)
        sp[_SP_ES_OFF0], sp[_SP_ES_OFF1] = es.offset_m
        sp[_SP_N0], sp[_SP_N1] = ob.count
        sp[_SP_LAM0], sp[_SP_LAM1] = ob.ref_lambda
        sp[_SP_XI0], sp[_SP_XI1] = ob.ref_xi
        sp[_SP_EL0], sp[_SP_EL1] = ob.elevation_rad
        sp[_SP_OFF0], sp[_SP_OFF1] = ob.offset_m
        sp[_SP_SPD0], sp[_SP_SPD1] = ob.speed_m_s
        sp[_SP_TC0], sp[_SP_TC1] = ob.crossing_time_s
        sp[_SP_R0], sp[_SP_R1] = ob.radius_m
        sp[_SP_BOUNCE] = ob.bounce_prob
        sp[_SP_BOX_LO : _SP_BOX_LO + 3], sp[_SP_BOX_HI : _SP_BOX_HI + 3] = ob.box_min_m, ob.box_max_m
        sp[_SP_TIP_STD], sp[_SP_MISS_P] = sensor.tip_noise_std_m, sensor.missing_reading_prob
        sp[_SP_OPOS_STD], sp[_SP_OVEL_STD] = sensor.obstacle_position_noise_std_m, sensor.obstacle_velocity_noise_std_m_s
        lo, hi = ob.initial_clearance_m
        sp[_SP_IC_LO], sp[_SP_IC_HI] = lo, np.inf if hi is None else hi
        sp[_SP_KEEPOUT_TOP] = sc.base_keepout_m + 1e-12  # as _reject_reason's column
        sp[_SP_BODY_R], sp[_SP_MARGIN], sp[_SP_RETRIES] = arm.body_radius_m, sc.avoid_margin_m, sc.max_retries
        sp[_SP_GRID_D], sp[_SP_GRID_S] = arm.tendon_distance_m, 1.0
        sp[_SP_SPACING], sp[_SP_TWO], sp[_SP_THREE] = 0.002, 2.0, 3.0  # _certificate_reference's spacing_m
        sp[_SP_VSTEP] = arm.max_tendon_speed_m_s * arm.dt_s  # as _certificate_reference's
        return sp

    @property
    def kernel_args(self) -> Tuple[Any, ...]:
        """The arguments of the compiled sampler after ``(rng, ...)`` minus ``T, K``: ``(params, grid,
        grid_bodies, grid_spheres, xi_body, xi_avoid, t, guard, native_next64)`` (what
        :func:`cc_rl.envs.core.sample_and_load` takes; the guard read now)."""
        return (self.params, self.grid, self.grid_bodies, self.grid_spheres, self.xi_body, self.xi_avoid, self.t,
                _GUARD_M, self.native_next64)

    def draw_into(self, sim: Any, i: int, rng: Any) -> int:
        """Draw arm ``i``'s next episode from ``rng`` straight into ``sim`` (a BatchSim for this T and K):
        :meth:`cc_rl.envs.batch_sim.BatchSim.load_sampled`, whose status it returns."""
        return sim.load_sampled(i, rng, self)

    def draw(self, rng: np.random.Generator) -> Tuple[int, Tuple[np.ndarray, ...]]:
        """The kernel's ``(status, (f, pos, vel, tip_noise, missing, pos_noise, vel_noise, counts))``."""
        out = sample_nb(rng, self.params, self.T, self.K, self.grid, self.grid_bodies, self.grid_spheres,
                         self.xi_body, self.xi_avoid, self.t, _GUARD_M, self.native_next64)
        return out[0], out[1:]

    def sample_with_stats(self, rng: np.random.Generator) -> Tuple[EpisodeSpec, Dict[str, Any]]:
        """As :func:`sample_episode_with_stats`. With more than ``_RETRY_CHUNK`` retries the draws run in
        chunks (the same stream: a chunk goes on where the last one stopped), and after
        ``_PROGRESS_AFTER_S`` seconds each failed chunk prints a progress line to stderr."""
        total = self.scenario.max_retries
        done, counts_sum, t0 = 0, np.zeros(len(_REASONS), dtype=np.int64), time.monotonic()
        sp = self.params
        try:
            while True:
                chunk = min(_RETRY_CHUNK, total - done)
                sp[_SP_RETRIES] = chunk
                state = rng.bit_generator.state
                status, (f, pos, vel, tn, miss, pn, vn, counts) = self.draw(rng)
                if status != _EXHAUSTED or done + chunk >= total:
                    break
                done, counts_sum = done + chunk, counts_sum + counts
                if time.monotonic() - t0 > _PROGRESS_AFTER_S:
                    print(f"cc_rl: scenario {self.scenario.name!r}: {done}/{total} draws rejected so far "
                          f"({dict(zip(_REASONS, counts_sum.tolist()))})", file=sys.stderr, flush=True)
        finally:
            sp[_SP_RETRIES] = total
        counts = counts + counts_sum
        rejections = {_REASONS[j]: int(c) for j, c in enumerate(counts) if c}
        if status == _OK:
            K = self.K
            spec = EpisodeSpec(
                q_true0=f[_F_Q0 : _F_Q0 + 3].copy(), q_hat0=f[_F_QHAT0 : _F_QHAT0 + 3].copy(), goal=f[_F_GOAL : _F_GOAL + 3].copy(),
                obstacle_radius=f[_F_RAD : _F_RAD + K].copy(), obstacle_present=f[_F_RAD + K : _F_RAD + 2 * K] > 0.5,
                obstacle_pos=pos, obstacle_vel=vel, tip_noise=tn, reading_missing=miss, obstacle_pos_noise=pn,
                obstacle_vel_noise=vn, true_tendon_distance_m=float(f[_F_D]), true_length_scale=float(f[_F_S]),
                certificate_q=f[_F_RAD + 2 * K : _F_RAD + 2 * K + 3].copy(),
            )
            return spec, {"rejections": rejections, "q_goal": f[_F_QGOAL : _F_QGOAL + 3].copy()}
        if status == _BOX_TOO_SMALL:
            ob = self.scenario.obstacles
            raise ValueError(f"bounce box {ob.box_min_m}..{ob.box_max_m} is too small for radius up to {ob.radius_m[1]} m")
        if status == _UNDECIDED:  # rare: replay this chunk's draws with the reference code
            rng.bit_generator.state = state
            sc = dataclasses.replace(self.scenario, max_retries=total - done) if done else self.scenario
            try:
                spec, extras = _reference_sample(rng, sc, self.arm, self.sensor, self.T, self.K)
            except RuntimeError as e:  # exhausted in the last chunk: say so for all the draws
                raise RuntimeError(f"scenario {self.scenario.name!r}: no acceptable episode in {total} draws "
                                   f"({done} in earlier chunks, rejections {dict(zip(_REASONS, counts_sum.tolist()))}); {e}") from None
            for j, c in enumerate(counts_sum.tolist()):
                if c:
                    extras["rejections"][_REASONS[j]] = extras["rejections"].get(_REASONS[j], 0) + c
            return spec, extras
        raise RuntimeError(f"scenario {self.scenario.name!r}: no acceptable episode in {total} draws; rejections {rejections}")

    def sample(self, rng: np.random.Generator) -> EpisodeSpec:
        return self.sample_with_stats(rng)[0]


def _reference_sample(rng: np.random.Generator, sc: Scenario, arm: ArmConfig, sensor: SensorConfig, T: int, K: int) -> Tuple[EpisodeSpec, Dict[str, Any]]:
    """The plain numpy definition of sample_episode_with_stats (what the kernel reproduces)."""
    rejections: Dict[str, int] = {}
    for _ in range(sc.max_retries):
        spec, extras = _sample_once(rng, sc, arm, sensor, T, K)
        reason = _reject_reason(spec, sc, arm, extras)
        if reason is None:
            spec = dataclasses.replace(spec, certificate_q=extras["certificate_q"])
            return spec, {"rejections": rejections, "q_goal": extras["q_goal"]}
        rejections[reason] = rejections.get(reason, 0) + 1
    raise RuntimeError(f"scenario {sc.name!r}: no acceptable episode in {sc.max_retries} draws; rejections {rejections}")


def sample_episode_with_stats(
    rng: np.random.Generator, scenario: Scenario, arm: ArmConfig, sensor: Optional[SensorConfig] = None,
    ekf: Optional[EKFConfig] = None, max_steps: Optional[int] = None, max_obstacles: int = 3,
) -> Tuple[EpisodeSpec, Dict[str, Any]]:
    """As :func:`sample_episode`, also returning ``{"rejections": {reason: count}, "q_goal": (3,)}``."""
    if not isinstance(rng, np.random.Generator):
        raise ValueError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
    if ekf is not None and not isinstance(ekf, EKFConfig):
        raise ValueError(f"ekf must be an EKFConfig or None (pass max_steps by keyword), got {type(ekf).__name__}")
    return EpisodeSampler(scenario, arm, sensor, max_steps, max_obstacles).sample_with_stats(rng)


def _check_sampler_args(scenario: Any, arm: Any, sensor: Any, max_steps: Any, max_obstacles: Any) -> SensorConfig:
    """Validate EpisodeSampler's arguments; returns the sensor (None -> the scenario's)."""
    if not isinstance(scenario, Scenario):
        raise ValueError(f"scenario must be a Scenario (use load_scenario(name)), got {type(scenario).__name__}")
    if not isinstance(arm, ArmConfig):
        raise ValueError(f"arm must be an ArmConfig, got {type(arm).__name__}")
    if max_steps is None or isinstance(max_steps, bool) or not isinstance(max_steps, (int, np.integer)) or max_steps < 1:
        raise ValueError(f"max_steps must be an int >= 1, got {max_steps!r}")
    if isinstance(max_obstacles, bool) or not isinstance(max_obstacles, (int, np.integer)) or max_obstacles < 0:
        raise ValueError(f"max_obstacles must be an int >= 0, got {max_obstacles!r}")
    if scenario.obstacles.count[1] > max_obstacles:
        raise ValueError(f"scenario {scenario.name!r} obstacles.count max {scenario.obstacles.count[1]} exceeds max_obstacles={max_obstacles}")
    lo, hi = arm.tendon_min_m, arm.tendon_max_m
    for field, spec in (("start", scenario.start), ("goal", scenario.goal)):
        # a fixed configuration outside the limits would be clipped silently (a file in mm puts start
        # and goal at the same clipped corner): refuse it, naming the field, the value and the limits
        if spec.mode == "fixed" and not all(lo <= v <= hi for v in spec.q_m):
            raise ValueError(f"scenario {scenario.name!r} field {field}.q_m = {list(spec.q_m)} lies outside the arm's tendon limits [{lo}, {hi}] m")
    sensor = resolve_sensor(scenario) if sensor is None else sensor
    if not isinstance(sensor, SensorConfig):
        raise ValueError(f"sensor must be a SensorConfig or None, got {type(sensor).__name__}")
    return sensor


def sample_episode(
    rng: np.random.Generator, scenario: Scenario, arm: ArmConfig, sensor: Optional[SensorConfig] = None,
    ekf: Optional[EKFConfig] = None, max_steps: Optional[int] = None, max_obstacles: int = 3,
) -> EpisodeSpec:
    """Draw one episode from ``rng`` (all randomness; deterministic) -> :class:`EpisodeSpec`.

    ``sensor`` is used verbatim (build it with :func:`resolve_sensor`; None -> the scenario's);
    ``ekf`` is accepted for the contract but unused (the initial estimate follows ``scenario.estimate``);
    ``max_steps`` = T (required, pass by keyword), ``max_obstacles`` = K slots. Rejected draws are
    redrawn up to ``scenario.max_retries`` times, then RuntimeError.
    """
    return sample_episode_with_stats(rng, scenario, arm, sensor, ekf, max_steps, max_obstacles)[0]


# --------------------------------------------------------------------------------------------------
# What the motor limit changes: python -m cc_rl.scenarios
# --------------------------------------------------------------------------------------------------
def motor_limit_effect(scenario: Scenario, arm: ArmConfig, episodes: int = 200, seed: int = 0, T: int = 400, K: int = 3) -> Dict[str, Any]:
    """Draw ``episodes`` episodes of ``scenario`` as if the motors were 1000 times faster (the
    certificate then only asks for a safe configuration, nearly v0's static check) and count how many
    of them have no certificate under the real motor limit: episodes a static check accepts but no
    speed-limited move-and-hold can keep clear."""
    fast = dataclasses.replace(arm, max_tendon_speed_m_s=1000.0 * arm.max_tendon_speed_m_s)
    sampler = EpisodeSampler(scenario, fast, resolve_sensor(scenario), T, K)
    rng = np.random.default_rng(seed)
    specs = [sampler.sample(rng) for _ in range(episodes)]
    failing = sum(avoidance_certificate(s, arm, margin_m=scenario.avoid_margin_m) is None for s in specs)
    return {"scenario": scenario.name, "episodes": episodes, "seed": seed, "no_motor_limited_certificate": int(failing)}


def _main(argv: Optional[Any] = None) -> int:
    import argparse

    ap = argparse.ArgumentParser(prog="python -m cc_rl.scenarios", description="How many statically avoidable episodes the motor limit makes unavoidable.")
    ap.add_argument("--episodes", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    arm = ArmConfig()
    cases = [(n, load_scenario(n)) for n in SCENARIOS]
    cases.append(("random, spheres at 0.2-0.3 m/s", load_scenario("random", {"obstacles.speed_m_s": [0.2, 0.3], "obstacles.crossing_time_s": [0.3, 2.0]})))
    print(f"| scenario | episodes a static check accepts | without a motor-limited certificate |\n|---|---|---|")
    for label, sc in cases:
        r = motor_limit_effect(sc, arm, args.episodes, args.seed)
        print(f"| {label} | {r['episodes']} | {r['no_motor_limited_certificate']} ({100 * r['no_motor_limited_certificate'] / r['episodes']:.1f} %) |", flush=True)
    return 0


if __name__ == "__main__":
    import sys

    sys.exit(_main())
