"""One dataclass per concern, defaults from the paper's Table I, validated once at construction.

Every physical knob of cc_rl is defined here exactly once, with its unit in the field name. Where the
paper is silent (model.md §6) the value is a documented choice of this project.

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
from typing import Any, Mapping, Type, TypeVar

T = TypeVar("T")


def _require(cls_name: str, field: str, ok: bool, what: str, value: Any) -> None:
    if not ok:
        raise ValueError(f"{cls_name}.{field} {what}, got {value!r}")


def _finite_positive(obj: Any, *fields: str) -> None:
    for f in fields:
        v = getattr(obj, f)
        _require(type(obj).__name__, f, isinstance(v, (int, float)) and math.isfinite(v) and v > 0, "must be a finite number > 0", v)


def _finite_nonneg(obj: Any, *fields: str) -> None:
    for f in fields:
        v = getattr(obj, f)
        _require(type(obj).__name__, f, isinstance(v, (int, float)) and math.isfinite(v) and v >= 0, "must be a finite number >= 0", v)


@dataclasses.dataclass(frozen=True)
class ArmConfig:
    """The tendon-driven segment (model.md §1-2).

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
        _require(n, "missing_reading_prob", isinstance(p, (int, float)) and 0.0 <= p < 1.0, "must lie in [0, 1)", p)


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
        _require(n, "n_psp", isinstance(self.n_psp, int) and not isinstance(self.n_psp, bool) and self.n_psp >= 1, "must be an int >= 1", self.n_psp)
        _require(n, "whole_body", isinstance(self.whole_body, bool), "must be a bool", self.whole_body)

    @property
    def psp_xi(self) -> tuple:
        """Backbone coordinates of the PSPs, tip first."""
        return tuple((self.n_psp - k) / self.n_psp for k in range(self.n_psp))


@dataclasses.dataclass(frozen=True)
class TaskConfig:
    """What the benchmark asks and how it pays (per step ``r``, all terms documented in the env).

    ``r = - distance_weight_1_m * |p_tip - p_goal| - collision_penalty * collided
          - effort_weight * mean(action^2)``, judged on the true arm. Success: the true tip within
    ``goal_tolerance_m`` of the goal at the last step of the episode and no collision in the episode.
    """

    max_episode_steps: int = 400  # 10 s at 40 Hz
    goal_tolerance_m: float = 0.01
    terminate_on_collision: bool = True  # False: carry on and pay cost
    distance_weight_1_m: float = 10.0
    collision_penalty: float = 10.0
    effort_weight: float = 0.01

    def __post_init__(self) -> None:
        n = type(self).__name__
        m = self.max_episode_steps
        _require(n, "max_episode_steps", isinstance(m, int) and not isinstance(m, bool) and m >= 1, "must be an int >= 1", m)
        _finite_positive(self, "goal_tolerance_m")
        _finite_nonneg(self, "distance_weight_1_m", "collision_penalty", "effort_weight")
        _require(n, "terminate_on_collision", isinstance(self.terminate_on_collision, bool), "must be a bool", self.terminate_on_collision)


def from_dict(cls: Type[T], values: Mapping[str, Any] | None = None) -> T:
    """Build ``cls`` from a partial mapping; unknown keys raise a ``ValueError`` naming them."""
    values = dict(values or {})
    names = {f.name for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    unknown = sorted(set(values) - names)
    if unknown:
        raise ValueError(f"unknown {cls.__name__} field(s) {unknown}; valid fields: {sorted(names)}")
    return cls(**values)  # type: ignore[call-arg]
