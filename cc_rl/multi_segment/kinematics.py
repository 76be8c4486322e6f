"""Piecewise-constant-curvature kinematics of an arm of S tendon-driven segments (docs/model.md §7).

Segment ``j`` (0 at the base) is the single segment of :mod:`cc_rl.reference.kinematics`: three tendons at
distance ``d_j`` from its backbone, at 90°, 210° and 330° in its own base frame, a constant-curvature
arc given by its three tendon lengths. Its base frame is the tip frame of segment ``j - 1`` (the
torsion-free frame of the arc, so there is no twist between segments), and the arm's pose at a
point is the product of the segments' transforms before it with the part of its own arc up to it.

* Actuator space: ``q`` of shape ``(..., S, 3)``, row ``j`` the tendon lengths of segment ``j`` (m),
  measured along that segment only. (In a real arm the tendons of a distal segment run through the
  proximal ones; mapping motor displacements to these per-segment lengths is the actuation's
  concern, not the kinematics'.)
* A body point is ``(segment j, xi)``, ``xi`` in [0, 1] along segment ``j``.
* Jacobians are against all ``3 S`` tendon lengths in that order: ``(..., 3, 3 S)``. A point on
  segment ``j`` does not move with the tendons of segments after ``j``.

With ``S = 1`` every function returns the single segment's numbers bit for bit: the arm of
:mod:`cc_rl.reference.kinematics`, which the one-segment envs use.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Mapping, Optional, Sequence, Tuple, Union

import numpy as np

from cc_rl.config import ArmConfig
from cc_rl.reference import kinematics as kin

ArrayLike = Union[float, np.ndarray]
#: One tendon distance from the backbone (m) for every segment, or one per segment.
Distances = Union[float, Sequence[float], np.ndarray]


#: The :class:`~cc_rl.config.ArmConfig` fields a segment may set for itself (``segment_arms``); the
#: others (``body_radius_m``, ``dt_s``) belong to the whole arm.
SEGMENT_FIELDS: Tuple[str, ...] = ("tendon_distance_m", "rest_length_m", "tendon_min_m", "tendon_max_m", "max_tendon_speed_m_s")


@dataclasses.dataclass(frozen=True, eq=False)
class SegmentedArm:
    """The arm of ``S`` segments, one :class:`~cc_rl.config.ArmConfig` per segment (0 at the base).

    Each segment has its own tendon distance, rest length, tendon limits and motor limit
    (:data:`SEGMENT_FIELDS`); ``body_radius_m`` and ``dt_s`` are the arm's and must agree. The
    per-segment values are read as arrays that broadcast against tendon lengths ``(..., S, 3)``:
    ``tendon_distance_m`` and ``rest_length_m`` (S,), ``tendon_min_m``, ``tendon_max_m`` and
    ``max_tendon_speed_m_s`` (S, 3), one entry per tendon (read-only). An arm whose segments are all
    the same is :func:`segmented` of one ``ArmConfig``, and every multi-segment function takes either.
    """

    segments: Tuple[ArmConfig, ...]
    #: (S,) m: each segment's tendon distance from its backbone
    tendon_distance_m: np.ndarray = dataclasses.field(init=False, repr=False)
    #: (S,) m: each segment's backbone length when straight
    rest_length_m: np.ndarray = dataclasses.field(init=False, repr=False)
    #: (S, 3) m: the lower end stop of each tendon
    tendon_min_m: np.ndarray = dataclasses.field(init=False, repr=False)
    #: (S, 3) m: the upper end stop of each tendon
    tendon_max_m: np.ndarray = dataclasses.field(init=False, repr=False)
    #: (S, 3) m/s: the motor limit of each tendon
    max_tendon_speed_m_s: np.ndarray = dataclasses.field(init=False, repr=False)

    def __post_init__(self) -> None:
        segs = tuple(self.segments)
        if not segs or any(not isinstance(a, ArmConfig) for a in segs):
            raise ValueError(f"segments must be a non-empty sequence of ArmConfig, got {self.segments!r}")
        for name in ("body_radius_m", "dt_s"):
            values = [getattr(a, name) for a in segs]
            if any(v != values[0] for v in values):
                raise ValueError(f"{name} belongs to the whole arm: every segment must have the same, got {values}")
        object.__setattr__(self, "segments", segs)
        for name in SEGMENT_FIELDS:
            v = np.array([getattr(a, name) for a in segs], dtype=np.float64)
            if name not in ("tendon_distance_m", "rest_length_m"):
                v = np.repeat(v[:, None], 3, axis=1)  # one entry per tendon
            v.setflags(write=False)
            object.__setattr__(self, name, v)

    @property
    def n_segments(self) -> int:
        return len(self.segments)

    @property
    def uniform(self) -> bool:
        """Whether every segment is the same arm (the results of one ``ArmConfig``, float for float)."""
        return all(a == self.segments[0] for a in self.segments)

    @property
    def body_radius_m(self) -> float:
        return self.segments[0].body_radius_m

    @property
    def dt_s(self) -> float:
        return self.segments[0].dt_s

    @classmethod
    def from_overrides(cls, arm: ArmConfig, n_segments: int, overrides: Optional[Sequence[Optional[Mapping[str, Any]]]]) -> "SegmentedArm":
        """``n_segments`` segments of ``arm``, segment ``j`` with the fields of ``overrides[j]`` (a dict
        of :data:`SEGMENT_FIELDS`, or None for ``arm`` itself); ``overrides`` None: every segment is
        ``arm``. ValueError naming the segment and the problem (a wrong count, an unknown or shared
        field, an invalid value)."""
        if overrides is None:
            return cls((arm,) * n_segments)
        if isinstance(overrides, (str, bytes, Mapping)) or not hasattr(overrides, "__len__") or len(overrides) != n_segments:
            raise ValueError(
                f"segment_arms must be a list of one dict (or None) per segment ({n_segments}), base segment first, got {overrides!r}"
            )
        segs = []
        for j, o in enumerate(overrides):
            if o is None:
                segs.append(arm)
                continue
            if not isinstance(o, Mapping):
                raise ValueError(f"segment_arms[{j}] must be a dict of {list(SEGMENT_FIELDS)} or None, got {o!r}")
            bad = [k for k in o if k not in SEGMENT_FIELDS]
            if bad:
                shared = [k for k in bad if k in ("body_radius_m", "dt_s")]
                why = f"{shared} belong to the whole arm (set them in the arm section)" if shared else f"unknown field(s) {bad}"
                raise ValueError(f"segment_arms[{j}]: {why}; a segment may set {list(SEGMENT_FIELDS)}")
            try:
                segs.append(dataclasses.replace(arm, **dict(o)))
            except (TypeError, ValueError) as e:
                raise ValueError(f"segment_arms[{j}]: {e}") from None
        return cls(tuple(segs))


def segmented(arm: Union[ArmConfig, SegmentedArm], n_segments: int) -> SegmentedArm:
    """``arm`` as the arm of ``n_segments`` segments: a :class:`SegmentedArm` of that many segments
    as it is, or an ``ArmConfig`` repeated for every segment. ValueError on another count or type."""
    if isinstance(arm, ArmConfig):
        return SegmentedArm((arm,) * n_segments)
    if not isinstance(arm, SegmentedArm):
        raise ValueError(f"arm must be an ArmConfig or a SegmentedArm, got {type(arm).__name__}")
    if arm.n_segments != n_segments:
        raise ValueError(f"the arm has {arm.n_segments} segments, the tendon lengths {n_segments}")
    return arm


def _check_q(q: ArrayLike) -> np.ndarray:
    q = np.asarray(q, dtype=np.float64)
    if q.ndim < 2 or q.shape[-1] != 3 or q.shape[-2] < 1:
        raise ValueError(f"q must have shape (..., S, 3) (S >= 1 segments of three tendon lengths in m), got shape {q.shape}")
    if not np.all(np.isfinite(q)):
        raise ValueError("q contains non-finite values (NaN or inf)")
    if np.any(q <= 0.0):
        raise ValueError(f"q must hold positive tendon lengths (m), got min {q.min():.6g}")
    return q


def tendon_distances(d: Distances, n_segments: int) -> np.ndarray:
    """``d`` (one tendon distance in m, or one per segment) as a contiguous float64 array (S,);
    ValueError if it has another length or is not finite and > 0."""
    dd = np.full(n_segments, float(np.asarray(d))) if np.ndim(d) == 0 else np.ascontiguousarray(d, dtype=np.float64)
    if dd.shape != (n_segments,):
        raise ValueError(f"d must be one tendon distance (m) or one per segment ({n_segments}), got shape {dd.shape}")
    if not np.all(np.isfinite(dd)) or np.any(dd <= 0.0):
        raise ValueError(f"d (tendon distance from the backbone, m) must be finite and > 0 for every segment, got {dd.tolist()}")
    return dd


def _check_segment(segment: int, n_segments: int) -> int:
    if isinstance(segment, bool) or not isinstance(segment, (int, np.integer)) or not 0 <= segment < n_segments:
        raise ValueError(f"segment must be an int in [0, {n_segments - 1}] (0 at the base), got {segment!r}")
    return int(segment)


def check_arm(q: ArrayLike, d: Distances = kin.TENDON_DISTANCE_M) -> tuple[np.ndarray, np.ndarray]:
    """``q`` as a float64 array of shape (..., S, 3) and ``d`` as one tendon distance per segment (S,);
    ValueError naming the problem (a shape, a non-finite or non-positive length or distance)."""
    q = _check_q(q)
    return q, tendon_distances(d, q.shape[-2])


def _segment_transforms(q: np.ndarray, dd: np.ndarray, n: int) -> list[np.ndarray]:
    """The full transforms ``T_i(q_i, 1)`` of segments ``0 .. n - 1``, each ``(batch, 4, 4)``."""
    return [kin.transform(q[..., i, :], 1.0, dd[i]) for i in range(n)]


def _bases(segments: list[np.ndarray], batch: tuple[int, ...]) -> np.ndarray:
    """Each segment's base pose from the transforms of the segments before it: ``(batch, n + 1, 4, 4)``
    for ``n`` transforms (the first is the identity, the last the end of segment ``n - 1``)."""
    out = np.empty(batch + (len(segments) + 1, 4, 4))
    out[..., 0, :, :] = np.eye(4)
    for j, T in enumerate(segments, start=1):
        out[..., j, :, :] = np.matmul(out[..., j - 1, :, :], T)
    return out


def base_transforms(q: ArrayLike, d: Distances = kin.TENDON_DISTANCE_M) -> np.ndarray:
    """Pose of each segment's base in the arm's base frame, shape ``(..., S, 4, 4)`` (the first is the
    identity; segment ``j``'s is the product of the full transforms of segments ``0 .. j - 1``)."""
    q, dd = check_arm(q, d)
    S = q.shape[-2]
    return _bases(_segment_transforms(q, dd, S - 1), q.shape[:-2])


def _point_args(q: ArrayLike, segment: int, d: Distances) -> tuple[np.ndarray, np.ndarray, int]:
    q, dd = check_arm(q, d)
    return q, dd, _check_segment(segment, q.shape[-2])


def transform(q: ArrayLike, segment: int, xi: ArrayLike = 1.0, d: Distances = kin.TENDON_DISTANCE_M) -> np.ndarray:
    """Pose at point ``xi`` of segment ``segment`` in SE(3), shape ``broadcast(q.shape[:-2], xi.shape) + (4, 4)``."""
    q, dd, j = _point_args(q, segment, d)
    local = kin.transform(q[..., j, :], xi, dd[j])
    if j == 0:
        return local
    return np.matmul(_bases(_segment_transforms(q, dd, j), q.shape[:-2])[..., j, :, :], local)


def position(q: ArrayLike, segment: int, xi: ArrayLike = 1.0, d: Distances = kin.TENDON_DISTANCE_M) -> np.ndarray:
    """Backbone point ``(segment, xi)`` (m), shape ``broadcast(q.shape[:-2], xi.shape) + (3,)``. To
    evaluate M points of N arms, pass ``q[:, None]`` (N, 1, S, 3) and ``xi`` of shape (M,)."""
    q, dd, j = _point_args(q, segment, d)
    local = kin.position(q[..., j, :], xi, dd[j])
    if j == 0:
        return local
    base = _bases(_segment_transforms(q, dd, j), q.shape[:-2])[..., j, :, :]
    return np.matmul(base[..., :3, :3], local[..., None])[..., 0] + base[..., :3, 3]


def tip_position(q: ArrayLike, d: Distances = kin.TENDON_DISTANCE_M) -> np.ndarray:
    """The arm's tip (the last segment's ``xi = 1``), shape ``q.shape[:-2] + (3,)`` (m)."""
    q = _check_q(q)
    return position(q, q.shape[-2] - 1, 1.0, d)


def jacobian(q: ArrayLike, segment: int, xi: ArrayLike = 1.0, d: Distances = kin.TENDON_DISTANCE_M) -> np.ndarray:
    """Analytic ``dp/dq`` of the point ``(segment, xi)`` against all ``3 S`` tendon lengths (m/m),
    shape ``broadcast(q.shape[:-2], xi.shape) + (3, 3 S)``; the columns of segments after
    ``segment`` are zero.

    For ``i < j = segment``: ``dp/dq_i = R_(0,i) dT_i/dq_i [P_i; 1]``, with ``R_(0,i)`` the rotation
    of segment ``i``'s base and ``P_i`` the point in segment ``i``'s tip frame; for ``i = j``:
    ``R_(0,j) J_j(q_j, xi)`` (:func:`cc_rl.reference.kinematics.jacobian`)."""
    q, dd, j = _point_args(q, segment, d)
    S = q.shape[-2]
    local = kin.jacobian(q[..., j, :], xi, dd[j])  # (B, 3, 3)
    B = local.shape[:-2]
    J = np.zeros(B + (3, 3 * S))
    if j == 0:
        J[..., :, 0:3] = local
        return J
    segments = _segment_transforms(q, dd, j)
    bases = _bases(segments, q.shape[:-2])  # (batch, j + 1, 4, 4)
    J[..., :, 3 * j : 3 * j + 3] = np.matmul(bases[..., j, :3, :3], local)
    # The point in the tip frame of segment i, from segment j - 1 down to 0: P_(j-1) is the point in
    # segment j's base frame, and P_(i-1) = T_i P_i.
    P = np.concatenate([kin.position(q[..., j, :], xi, dd[j]), np.ones(B + (1,))], axis=-1)  # homogeneous (B, 4)
    for i in range(j - 1, -1, -1):
        dT = kin.transform_jacobian(q[..., i, :], 1.0, dd[i])  # (batch, 4, 4, 3)
        dP = np.einsum("...rck,...c->...rk", dT[..., :3, :, :], P)  # the point's motion in segment i's base frame
        J[..., :, 3 * i : 3 * i + 3] = np.matmul(bases[..., i, :3, :3], dP)
        P = np.matmul(segments[i], P[..., None])[..., 0]
    return J


__all__ = [
    "SEGMENT_FIELDS",
    "SegmentedArm",
    "segmented",
    "check_arm",
    "base_transforms",
    "transform",
    "position",
    "tip_position",
    "jacobian",
]
