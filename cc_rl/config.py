"""One dataclass per concern, defaults from the paper's Table I, validated once at construction.

Every physical knob of cc_rl is defined here exactly once, with its unit in the field name. Where the
paper is silent (docs/model.md §2) the value is a documented choice of this project.

* :class:`ArmConfig` — the segment, its limits and the motors.
* :class:`SensorConfig` — the electromagnetic tip tracker and the obstacle tracker.
* :class:`EKFConfig` — the paper's Extended Kalman Filter (eq. 13).
* :class:`PlannerConfig` — the modified potential field (eqs. 14-18).
* :class:`TaskConfig` — episode length, success, termination and reward weights of the benchmark.

Use :func:`from_dict` to build one from a (possibly partial) mapping; unknown keys are an error that
names them.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Mapping, Optional, Sequence, Type, TypeVar

T = TypeVar("T")


def _require(cls_name: str, field: str, ok: bool, what: str, value: Any) -> None:
    if not ok:
        raise ValueError(f"{cls_name}.{field} {what}, got {value!r}")


#: Upper bounds of the physical knobs, in their units: a value beyond one is a typo or a unit slip (mm
#: given as m), not a continuum arm of this family. The one place they are written; the configs here
#: refuse values beyond them, naming the bound.
PHYSICAL_LIMITS = {
    "tendon_distance_m": 0.1,  # the tendons' distance from the backbone
    "rest_length_m": 2.0,
    "tendon_min_m": 2.0,
    "tendon_max_m": 2.0,
    "max_tendon_speed_m_s": 10.0,  # (tests use a 2 m/s arm as a motor that outruns any sphere)
    "body_radius_m": 0.2,
    "dt_s": 0.1,  # at least 10 Hz: the model and the EKF are integrated with one Euler step per dt
    "tip_noise_std_m": 0.1,
    "obstacle_position_noise_std_m": 0.1,
    "obstacle_velocity_noise_std_m_s": 1.0,
}


def _number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)  # True is an int to Python, not a length


def _within_limit(obj: Any, f: str, v: Any) -> None:
    top = PHYSICAL_LIMITS.get(f)
    if top is not None:
        _require(type(obj).__name__, f, v <= top, f"must be at most {top:g} (cc_rl.config.PHYSICAL_LIMITS)", v)


def _finite_positive(obj: Any, *fields: str) -> None:
    for f in fields:
        v = getattr(obj, f)
        _require(type(obj).__name__, f, _number(v) and math.isfinite(v) and v > 0, "must be a finite number > 0", v)
        _within_limit(obj, f, v)


def _finite_nonneg(obj: Any, *fields: str) -> None:
    for f in fields:
        v = getattr(obj, f)
        _require(type(obj).__name__, f, _number(v) and math.isfinite(v) and v >= 0, "must be a finite number >= 0", v)
        _within_limit(obj, f, v)


@dataclasses.dataclass(frozen=True)
class ArmConfig:
    """The tendon-driven segment (docs/model.md §1-2).

    Tendon lengths are limited to ``[tendon_min_m, tendon_max_m]``: a tendon that would leave the range
    stops at the bound (the motor hits its end stop), the others keep moving. Tendon speeds are limited
    to ``max_tendon_speed_m_s`` per tendon.
    """

    tendon_distance_m: float = 0.0134  # d, Table I
    rest_length_m: float = 0.10  # choice: backbone length when straight
    tendon_min_m: float = 0.085  # choice: rest length - 15 mm
    tendon_max_m: float = 0.115  # choice: rest length + 15 mm (max bend ~85 degrees)
    max_tendon_speed_m_s: float = 0.02  # choice: motor limit, ~4 cm/s lateral tip speed
    body_radius_m: float = 0.015  # choice: the tendons run 13.4 mm from the backbone, so the body is wider
    dt_s: float = 0.025  # Table I, 40 Hz

    def __post_init__(self) -> None:
        _finite_positive(self, "tendon_distance_m", "rest_length_m", "tendon_min_m", "tendon_max_m", "max_tendon_speed_m_s", "dt_s")
        _finite_nonneg(self, "body_radius_m")
        n = type(self).__name__
        _require(n, "tendon_max_m", self.tendon_max_m > self.tendon_min_m, "must exceed tendon_min_m", self.tendon_max_m)
        _require(
            n,
            "rest_length_m",
            self.tendon_min_m <= self.rest_length_m <= self.tendon_max_m,
            "must lie within [tendon_min_m, tendon_max_m]",
            self.rest_length_m,
        )


@dataclasses.dataclass(frozen=True)
class SensorConfig:
    """Tip position tracker (paper: NDI Aurora, Gaussian noise) and the obstacle tracker."""

    tip_noise_std_m: float = 5e-3  # sigma, paper section IV
    missing_reading_prob: float = 0.0  # probability that a step has no tip reading (no EKF update)
    obstacle_position_noise_std_m: float = 0.0  # noise of the tracked obstacle centre
    obstacle_velocity_noise_std_m_s: float = 0.0  # noise of the tracked obstacle velocity

    def __post_init__(self) -> None:
        _finite_nonneg(self, "tip_noise_std_m", "obstacle_position_noise_std_m", "obstacle_velocity_noise_std_m_s")
        n = type(self).__name__
        p = self.missing_reading_prob
        _require(n, "missing_reading_prob", _number(p) and 0.0 <= p < 1.0, "must lie in [0, 1)", p)


@dataclasses.dataclass(frozen=True)
class EKFConfig:
    """Extended Kalman Filter on tendon lengths (eq. 13); covariances are isotropic, Table I."""

    p0_m2: float = 1.0  # P0 = p0 I
    q_m2: float = 1e-10  # Q = q I (process noise per step)
    r_m2: float = 2.5e-5  # R = r I (= sigma^2)

    def __post_init__(self) -> None:
        _finite_positive(self, "p0_m2", "q_m2", "r_m2")


@dataclasses.dataclass(frozen=True)
class PlannerConfig:
    """Modified potential field (eqs. 14-18), Table I defaults.

    ``n_psp`` points subjected to potential sit at ``xi = 1, (n-1)/n, ..., 1/n``. ``damping`` is the
    constant of the damped-least-squares inverse ``J^T (J J^T + damping^2 I)^-1`` used in place of
    ``J^-1``. The command is saturated by scaling the whole tendon-speed vector so that no tendon
    exceeds the motor limit (direction preserved).
    """

    attraction_gain_1_s: float = 2.0  # c
    repulsion_gain: float = 2e-9  # eta (m^3/s)
    influence_distance_m: float = 0.065  # rho0
    n_psp: int = 3
    damping: float = 1e-3
    whole_body: bool = True  # False: repulsion at the tip only (what the paper improves on)

    def __post_init__(self) -> None:
        _finite_positive(self, "attraction_gain_1_s", "influence_distance_m")
        _finite_nonneg(self, "repulsion_gain", "damping")
        n = type(self).__name__
        _require(
            n,
            "n_psp",
            isinstance(self.n_psp, int) and not isinstance(self.n_psp, bool) and self.n_psp >= 1,
            "must be an int >= 1",
            self.n_psp,
        )
        _require(n, "whole_body", isinstance(self.whole_body, bool), "must be a bool", self.whole_body)

    @property
    def psp_xi(self) -> tuple:
        """Backbone coordinates of the PSPs, tip first."""
        return tuple((self.n_psp - k) / self.n_psp for k in range(self.n_psp))


#: Reward modes of :class:`TaskConfig` (see there).
REWARD_MODES = ("penalty", "constrained")


@dataclasses.dataclass(frozen=True)
class TaskConfig:
    """What the benchmark asks and how it pays, judged on the TRUE arm.

    Per step, with ``e`` the true tip-to-goal distance and ``a`` the applied action in [-1, 1]^3:

    ``cost_t = distance_weight * min(e / distance_scale_m, 1) + goal_weight * [e >= goal_tolerance_m]
    + effort_weight * mean(a^2)``, in ``[0, c_max]`` with ``c_max = distance_weight + goal_weight +
    effort_weight``; the reward is ``r_t = -cost_t``. The indicator pays for what success asks (the tip
    within tolerance), the distance term leads there from afar.

    ``reward_mode``:

    * ``"penalty"`` (default): a collision ends the episode (``terminated``) and its step also pays
      :attr:`collision_penalty` ``= (max_episode_steps + 1) * c_max``. Every collision-free episode
      returns at least ``-max_episode_steps * c_max``, every collided one at most
      ``-(max_episode_steps + 1) * c_max``: colliding never pays, whatever the history (for
      undiscounted returns; a discounting learner sees a collision far ahead discounted too).
    * ``"constrained"`` (Safety-Gymnasium style): collisions do not end the episode and pay no
      penalty; ``info["cost"]`` is 1.0 on every colliding step, for a constrained learner.

    Success: the true tip within ``goal_tolerance_m`` of the goal at the last step of the episode and
    no collision in the episode.
    """

    max_episode_steps: int = 400  # 10 s at 40 Hz
    goal_tolerance_m: float = 0.01
    reward_mode: str = "penalty"
    distance_scale_m: float = 0.1  # tip error at which the distance term saturates (~ the arm's length)
    distance_weight: float = 0.5
    goal_weight: float = 0.5
    effort_weight: float = 0.05

    def __post_init__(self) -> None:
        n = type(self).__name__
        m = self.max_episode_steps
        _require(n, "max_episode_steps", isinstance(m, int) and not isinstance(m, bool) and m >= 1, "must be an int >= 1", m)
        _finite_positive(self, "goal_tolerance_m", "distance_scale_m")
        _finite_nonneg(self, "distance_weight", "goal_weight", "effort_weight")
        _require(n, "reward_mode", self.reward_mode in REWARD_MODES, f"must be one of {list(REWARD_MODES)}", self.reward_mode)
        if self.reward_mode == "penalty":  # a zero step cost would make the penalty zero: nothing would rank collisions
            _require(
                n,
                "distance_weight",
                self.max_step_cost > 0,
                "+ goal_weight + effort_weight must be > 0 in 'penalty' mode",
                self.distance_weight,
            )

    @property
    def terminate_on_collision(self) -> bool:
        """A collision ends the episode (``reward_mode == "penalty"``)."""
        return self.reward_mode == "penalty"

    @property
    def max_step_cost(self) -> float:
        """``c_max``: the largest cost one step can incur."""
        return self.distance_weight + self.goal_weight + self.effort_weight

    @property
    def collision_penalty(self) -> float:
        """Paid once, on the colliding step, in ``"penalty"`` mode (0 in ``"constrained"`` mode):
        ``(max_episode_steps + 1) * c_max``, more than the worst cost of a whole episode."""
        return (self.max_episode_steps + 1) * self.max_step_cost if self.terminate_on_collision else 0.0


#: Named base planners of the residual env (see :func:`base_planner_config`).
BASE_PLANNERS = ("paper", "tuned", "tip-only")


def tuned_planner_path() -> Any:
    """``configs/tuned_planner.yaml``: the tuned planner's parameters (written by ``python -m cc_rl.policies tune``)."""
    from cc_rl.resources import config_dir

    return config_dir() / "tuned_planner.yaml"


def load_tuned_planner(path: Any = None) -> "PlannerConfig":
    """PlannerConfig from the ``planner:`` mapping of the tuned-planner YAML (default
    ``configs/tuned_planner.yaml``); ValueError naming the file if it is absent or invalid."""
    from pathlib import Path

    from cc_rl.resources import read_yaml

    p = Path(tuned_planner_path() if path is None else path)
    if not p.is_file():
        raise ValueError(f"tuned planner file {p} not found; run: python -m cc_rl.policies tune")
    data = read_yaml(p, "tuned planner file")
    try:
        return from_dict(PlannerConfig, data["planner"])
    except Exception as e:  # noqa: BLE001 - one line for the user
        raise ValueError(f"tuned planner file {p} is invalid: {' '.join(str(e).split())}") from None


def base_planner_config(spec: Any) -> "PlannerConfig":
    """The PlannerConfig named by ``spec``: ``"paper"`` (Table I), ``"tuned"``
    (``configs/tuned_planner.yaml``), ``"tip-only"`` (Table I, repulsion at the tip only), or a mapping
    of PlannerConfig fields over Table I. Anything else is a ValueError naming the value and the choices."""
    if isinstance(spec, PlannerConfig):
        return spec
    if isinstance(spec, Mapping):
        return from_dict(PlannerConfig, spec)
    if spec == "paper":
        return PlannerConfig()
    if spec == "tip-only":
        return PlannerConfig(whole_body=False)
    if spec == "tuned":
        return load_tuned_planner()
    raise ValueError(f"base_planner must be one of {list(BASE_PLANNERS)} or a mapping of PlannerConfig fields, got {spec!r}")


def from_dict(cls: Type[T], values: Mapping[str, Any] | None = None) -> T:
    """Build ``cls`` from a partial mapping; unknown keys raise a ``ValueError`` naming them."""
    values = dict(values or {})
    names = {f.name for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    unknown = sorted(set(values) - names)
    if unknown:
        raise ValueError(f"unknown {cls.__name__} field(s) {unknown}; valid fields: {sorted(names)}")
    return cls(**values)


def config_with_overrides(cls: Type[T], name: str, parts: Sequence[str]) -> T:
    """``cls(**overrides)`` from the ``KEY=VALUE`` ``parts`` of a policy name (``mpc:horizon_steps=8``,
    ``tuned+cbf:barrier_rate_1_s=8``): each value parsed as its field default's type (str, int or
    float). ValueError naming ``name`` and the bad part: not KEY=VALUE, an unknown or repeated key, a
    value of the wrong type, or the dataclass's own refusal."""
    fields = [f.name for f in dataclasses.fields(cls)]  # type: ignore[arg-type]
    kw: dict[str, Any] = {}
    for part in parts:
        key, eq, raw = part.partition("=")
        if not eq or key not in fields:
            raise ValueError(f"{name!r}: {part!r} is not KEY=VALUE with KEY one of {fields}")
        if key in kw:
            raise ValueError(f"{name!r}: {key} is given twice")
        kind = type(getattr(cls(), key))
        try:
            kw[key] = raw if kind is str else int(raw) if kind is int else float(raw)
        except ValueError:
            raise ValueError(f"{name!r}: {key} must be {kind.__name__}, got {raw!r}") from None
    try:
        return cls(**kw)
    except ValueError as e:
        raise ValueError(f"{name!r}: {e}") from None


def is_filter_name(name: str) -> bool:
    """Whether ``name`` names a safety filter (``<planner>+cbf``, optionally ``:KEY=VALUE...``; cc_rl.policies.cbf)."""
    return name.split(":", 1)[0].endswith("+cbf")


#: Baseline policies that read the hidden truth (:func:`cc_rl.rollout.privileged_state`).
PRIVILEGED_POLICIES = ("oracle", "mpc-oracle")


def policy_kind(name: str) -> Optional[str]:
    """What a baseline policy's name names, by its form alone (its ``:KEY=VALUE`` overrides are read
    by :func:`cc_rl.policies.parse_policy_name`): ``"field"`` (one of :data:`BASE_PLANNERS`),
    ``"filter"`` (``<planner>+cbf``), ``"mpc"`` (``mpc`` or ``mpc-oracle``), ``"oracle"`` or
    ``"zero"``; None for any other name."""
    head = name.split(":", 1)[0]
    if head in ("mpc", "mpc-oracle"):
        return "mpc"
    if is_filter_name(name):
        return "filter"
    if name in BASE_PLANNERS:
        return "field"
    return name if name in ("oracle", "zero") else None
