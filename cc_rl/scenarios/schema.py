"""The scenario YAML schema: validated :class:`Scenario` dataclasses, :func:`load_scenario`,
:func:`resolve_sensor`, and the episode contract :class:`EpisodeSpec`."""

from __future__ import annotations

import copy
import dataclasses
import math
from pathlib import Path as FsPath
from typing import Any, Dict, Mapping, Optional, Tuple, Union

import numpy as np

from cc_rl.config import SensorConfig, from_dict
from cc_rl.resources import config_dir, read_yaml

#: Upper bound of ``max_retries``: about 0.05-0.5 ms a draw, so an impossible scenario fails within seconds.
MAX_RETRIES_LIMIT = 10_000
SCENARIO_DIR = config_dir() / "scenarios"
#: The paper's set-ups, then the benchmark's first three: the order of tables and of ``--scenario all``.
_FIRST = ("paper-tip", "paper-body", "random", "transient", "mismatch")


def bundled_scenarios(folder: Any = SCENARIO_DIR) -> Tuple[str, ...]:
    """The names of the scenarios in ``folder`` (one ``<name>.yaml`` each): the paper's and the first
    three benchmark scenarios in their order, any other after them, alphabetically."""
    names = sorted(p.stem for p in folder.glob("*.yaml"))
    return tuple(sorted(names, key=lambda n: (_FIRST.index(n) if n in _FIRST else len(_FIRST), n)))


#: Names of the bundled scenarios: the files ``configs/scenarios/<name>.yaml`` (:func:`bundled_scenarios`).
SCENARIOS: Tuple[str, ...] = bundled_scenarios()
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
        if (
            not isinstance(c, (list, tuple))
            or len(c) != 2
            or any(isinstance(x, bool) or not isinstance(x, int) for x in c)
            or not 0 <= c[0] <= c[1]
        ):
            _fail("obstacles.count", "must be a [min, max] pair of ints with 0 <= min <= max", c)
        object.__setattr__(self, "count", (int(c[0]), int(c[1])))
        object.__setattr__(self, "radius_m", _range("obstacles.radius_m", self.radius_m, 1e-4, 0.05))
        object.__setattr__(self, "speed_m_s", _range("obstacles.speed_m_s", self.speed_m_s, 0.0, 1.0))
        _num("obstacles.bounce_prob", self.bounce_prob, 0.0, 1.0)
        lo, hi = _vec("obstacles.box_min_m", self.box_min_m), _vec("obstacles.box_max_m", self.box_max_m)
        if any(h <= low for low, h in zip(lo, hi)):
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
        for f, cls in (
            ("start", StartSpec),
            ("goal", GoalSpec),
            ("estimate", EstimateSpec),
            ("obstacles", ObstacleSpec),
            ("mismatch", MismatchSpec),
        ):
            v = getattr(self, f)
            if not isinstance(v, cls):
                object.__setattr__(self, f, _build(cls, f, v))
        if not isinstance(self.sensor, Mapping):
            _fail("sensor", "must be a mapping of SensorConfig fields", self.sensor)
        unknown = sorted(set(self.sensor) - set(_SENSOR_FIELDS))
        if unknown:
            raise ValueError(
                f"unknown scenario field(s) {[f'sensor.{u}' for u in unknown]}; valid fields of sensor: {sorted(_SENSOR_FIELDS)}"
            )
        try:
            from_dict(SensorConfig, self.sensor)
        except ValueError as e:
            raise ValueError(f"scenario field sensor: {e}") from None
        object.__setattr__(self, "sensor", dict(self.sensor))
        _num("avoid_margin_m", self.avoid_margin_m, 0.0, 0.05)
        _num("base_keepout_m", self.base_keepout_m, 0.0, 0.1)
        m = self.max_retries
        if isinstance(m, bool) or not isinstance(m, int) or not 1 <= m <= MAX_RETRIES_LIMIT:
            _fail(
                "max_retries",
                f"must be an int in [1, {MAX_RETRIES_LIMIT}] (a scenario that needs more draws per episode is "
                "all but impossible: widen its ranges instead)",
                m,
            )
        lo = self.obstacles.initial_clearance_m[0]
        if lo < self.avoid_margin_m and self.obstacles.count[1] > 0:
            _fail(
                "obstacles.initial_clearance_m",
                "min must be >= avoid_margin_m (the initial body must be clear)",
                self.obstacles.initial_clearance_m,
            )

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
                    raise ValueError(
                        f"unknown scenario field {key!r}: {p!r} is not a section; sections: "
                        f"{sorted(k for k, v in d.items() if isinstance(v, dict))}"
                    )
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
