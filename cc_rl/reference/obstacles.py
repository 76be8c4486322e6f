"""Moving spherical obstacles: paths -> per-step trajectories, and body/obstacle distances.

A *path* is a small frozen dataclass of parameters; :func:`trajectory` turns it into the positions
and velocities of the sphere's centre at steps ``0..T`` (times ``t_k = k dt``), vectorised over time.

=============  =================================================================================
path type      motion
=============  =================================================================================
``linear``     constant velocity from ``start_m`` (the paper, section IV: 0.04 m/s)
``bounce``     constant speed inside an axis-aligned box; the *surface* of the sphere reflects
               elastically off the walls, i.e. the centre stays in the box shrunk by the radius
``waypoints``  piecewise-linear through ``waypoints_m`` at constant speed; at the last waypoint it
               stops (``loop=False``) or returns to the first and repeats (``loop=True``)
=============  =================================================================================

Units: metres, seconds, m/s. At the instants of a reflection or a corner the velocity is the one
of the segment being entered (or, if the instant falls exactly on a wall, the outgoing one).
"""

from __future__ import annotations

import dataclasses
from typing import Any, Mapping, Tuple, Union

import numpy as np

from cc_rl._nb.jit import jit_borrowing_py, jit_kernel_py

PATH_TYPES: Tuple[str, ...] = ("linear", "bounce", "waypoints")


def _vec3(name: str, value: Any) -> np.ndarray:
    a = np.asarray(value, dtype=np.float64)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be 3 finite numbers (m or m/s), got {value!r}")
    a = a.copy()
    a.setflags(write=False)
    return a


@dataclasses.dataclass(frozen=True, eq=False)
class LinearPath:
    """Constant velocity ``velocity_m_s`` (3,) from ``start_m`` (3,) at t = 0."""

    start_m: np.ndarray
    velocity_m_s: np.ndarray

    def __post_init__(self) -> None:
        object.__setattr__(self, "start_m", _vec3("LinearPath.start_m", self.start_m))
        object.__setattr__(self, "velocity_m_s", _vec3("LinearPath.velocity_m_s", self.velocity_m_s))


@dataclasses.dataclass(frozen=True, eq=False)
class BouncePath:
    """Constant-speed motion reflecting elastically inside ``[box_min_m, box_max_m]`` (each (3,))."""

    start_m: np.ndarray
    velocity_m_s: np.ndarray
    box_min_m: np.ndarray
    box_max_m: np.ndarray

    def __post_init__(self) -> None:
        for f in ("start_m", "velocity_m_s", "box_min_m", "box_max_m"):
            object.__setattr__(self, f, _vec3(f"BouncePath.{f}", getattr(self, f)))
        if np.any(self.box_max_m <= self.box_min_m):
            raise ValueError(f"BouncePath.box_max_m must exceed box_min_m on every axis, got {self.box_min_m} .. {self.box_max_m}")


@dataclasses.dataclass(frozen=True, eq=False)
class WaypointPath:
    """Piecewise-linear motion through ``waypoints_m`` (M, 3), M >= 2, at ``speed_m_s``."""

    waypoints_m: np.ndarray
    speed_m_s: float
    loop: bool = False

    def __post_init__(self) -> None:
        w = np.asarray(self.waypoints_m, dtype=np.float64)
        if w.ndim != 2 or w.shape[1] != 3 or w.shape[0] < 2 or not np.all(np.isfinite(w)):
            raise ValueError(f"WaypointPath.waypoints_m must be finite with shape (M>=2, 3), got shape {w.shape}")
        seg = np.diff(np.vstack([w, w[:1]]) if self.loop else w, axis=0)
        if np.any(np.linalg.norm(seg, axis=1) <= 0.0):
            raise ValueError("WaypointPath.waypoints_m has consecutive duplicate points (zero-length segment)")
        w = w.copy()
        w.setflags(write=False)
        object.__setattr__(self, "waypoints_m", w)
        s = self.speed_m_s
        if not isinstance(s, (int, float)) or not np.isfinite(s) or s < 0:
            raise ValueError(f"WaypointPath.speed_m_s must be a finite number >= 0, got {s!r}")
        if not isinstance(self.loop, bool):
            raise ValueError(f"WaypointPath.loop must be a bool, got {self.loop!r}")


Path = Union[LinearPath, BouncePath, WaypointPath]


def path_from_dict(d: Mapping[str, Any]) -> Path:
    """Build a path from ``{"type": <one of PATH_TYPES>, **fields}`` (e.g. a YAML mapping)."""
    d = dict(d)
    kind = d.pop("type", None)
    classes = {"linear": LinearPath, "bounce": BouncePath, "waypoints": WaypointPath}
    if kind not in classes:
        raise ValueError(f"path type must be one of {list(PATH_TYPES)}, got {kind!r}")
    cls = classes[kind]
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(d) - names)
    if unknown:
        raise ValueError(f"unknown {kind} path field(s) {unknown}; valid fields: {sorted(names)}")
    return cls(**d)


def trajectory(path: Path, radius_m: float, T: int, dt: float) -> Tuple[np.ndarray, np.ndarray]:
    """Centre positions (T+1, 3) (m) and velocities (T+1, 3) (m/s) at steps ``0..T``, ``t = k dt``.

    ``radius_m`` (m) is the sphere's radius; it matters for ``bounce`` (the centre reflects off the
    box shrunk by it, and must start inside that shrunk box) and is validated for all types.
    """
    if not isinstance(T, (int, np.integer)) or isinstance(T, bool) or T < 0:
        raise ValueError(f"T (number of steps) must be an int >= 0, got {T!r}")
    if not np.isfinite(dt) or dt <= 0:
        raise ValueError(f"dt (s) must be finite and > 0, got {dt!r}")
    if not np.isfinite(radius_m) or radius_m < 0:
        raise ValueError(f"radius_m must be finite and >= 0, got {radius_m!r}")
    t = np.arange(T + 1, dtype=np.float64) * dt
    if isinstance(path, LinearPath):
        pos = path.start_m + t[:, None] * path.velocity_m_s
        vel = np.broadcast_to(path.velocity_m_s, pos.shape).copy()
        return pos, vel
    if isinstance(path, BouncePath):
        lo, hi = path.box_min_m + radius_m, path.box_max_m - radius_m
        if np.any(hi <= lo):
            raise ValueError(f"bounce box {path.box_min_m}..{path.box_max_m} is too small for radius {radius_m} m")
        if np.any(path.start_m < lo) or np.any(path.start_m > hi):
            raise ValueError(f"bounce start {path.start_m} must lie inside the box shrunk by the radius: {lo}..{hi}")
        W = hi - lo
        # Unfold the reflections: the free motion x = x0 + v t, folded by a triangle wave of period 2W.
        m = np.mod(path.start_m - lo + t[:, None] * path.velocity_m_s, 2.0 * W)
        pos = lo + W - np.abs(m - W)
        vel = np.where(m < W, 1.0, -1.0) * path.velocity_m_s
        return pos, vel
    if isinstance(path, WaypointPath):
        P = path.waypoints_m
        if path.loop:
            P = np.vstack([P, P[:1]])
        seg = np.diff(P, axis=0)
        seg_len = np.linalg.norm(seg, axis=1)
        cum = np.concatenate([[0.0], np.cumsum(seg_len)])
        total = cum[-1]
        arc = path.speed_m_s * t
        moving = np.ones_like(arc, dtype=bool)
        if path.loop:
            arc = np.mod(arc, total)
        else:
            moving = arc < total
            arc = np.minimum(arc, total)
        i = np.clip(np.searchsorted(cum, arc, side="right") - 1, 0, len(seg_len) - 1)
        frac = (arc - cum[i]) / seg_len[i]
        pos = P[i] + frac[:, None] * seg[i]
        vel = np.where(moving[:, None], path.speed_m_s * seg[i] / seg_len[i, None], 0.0)
        return pos, vel
    raise ValueError(f"path must be one of LinearPath, BouncePath, WaypointPath ({list(PATH_TYPES)}), got {type(path).__name__}")


def _check_polylines(points: np.ndarray, centres: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """Polylines (C, M>=2, 3) and centres (N, 3) as C-contiguous float64, or a ValueError naming the shape."""
    points = np.ascontiguousarray(points, dtype=np.float64)
    centres = np.ascontiguousarray(centres, dtype=np.float64)
    if points.ndim != 3 or points.shape[1] < 2 or points.shape[2] != 3:
        raise ValueError(f"points must have shape (C, M>=2, 3), got {points.shape}")
    if centres.ndim != 2 or centres.shape[1] != 3:
        raise ValueError(f"centres must have shape (N, 3), got {centres.shape}")
    return points, centres


def polyline_distance(points: np.ndarray, centres: np.ndarray) -> np.ndarray:
    """Distance (m) from each centre to each polyline.

    ``points`` (C, M, 3): C polylines of M >= 2 vertices (e.g. dense backbone points, base first);
    ``centres`` (N, 3). Returns (C, N): the point-to-segment distance minimised over the segments.
    """
    points, centres = _check_polylines(points, centres)
    a = points[:, :-1, None, :]  # (C, S, 1, 3)
    return _chord_distance((points[:, 1:] - points[:, :-1])[:, :, None, :], centres[None, None, :, :] - a)


def polyline_distance_paired(points: np.ndarray, centres: np.ndarray) -> np.ndarray:
    """:func:`polyline_distance` with the polylines and the centres paired: ``points`` (T, M, 3),
    ``centres`` (T, N, 3), the distance of ``centres[t]`` to polyline ``t``: (T, N) (m). The same
    arithmetic (e.g. a moving body against where each sphere is at each step)."""
    points = np.ascontiguousarray(points, dtype=np.float64)
    centres = np.ascontiguousarray(centres, dtype=np.float64)
    if points.ndim != 3 or points.shape[1] < 2 or points.shape[2] != 3 or centres.ndim != 3 or centres.shape[::2] != (points.shape[0], 3):
        raise ValueError(f"points must have shape (T, M>=2, 3) and centres (T, N, 3), got {points.shape} and {centres.shape}")
    a = points[:, :-1, None, :]  # (T, S, 1, 3)
    return _chord_distance((points[:, 1:] - points[:, :-1])[:, :, None, :], centres[:, None, :, :] - a)


def _chord_distance(ab: np.ndarray, ap: np.ndarray) -> np.ndarray:
    """The distance of each centre to the nearest chord: chords ``ab`` (X, S, 1, 3), centres relative to
    the chords' starts ``ap`` (X, S, N, 3); (X, N)."""
    denom = np.maximum(np.sum(ab * ab, axis=-1), 1e-300)
    h = np.clip(np.sum(ap * ab, axis=-1) / denom, 0.0, 1.0)
    diff = ap - h[..., None] * ab
    return np.sqrt(np.min(np.sum(diff * diff, axis=-1), axis=1))


@jit_borrowing_py
def polyline_dist2_point(points: np.ndarray, c: int, px: float, py: float, pz: float) -> float:
    """Squared distance (m^2) from point p to polyline ``points[c]`` (compiled; the operations of
    :func:`polyline_distance`)."""
    best = np.inf
    for m in range(points.shape[1] - 1):
        ax, ay, az = points[c, m, 0], points[c, m, 1], points[c, m, 2]
        bx, by, bz = points[c, m + 1, 0] - ax, points[c, m + 1, 1] - ay, points[c, m + 1, 2] - az
        wx, wy, wz = px - ax, py - ay, pz - az
        h = (wx * bx + wy * by + wz * bz) / max(bx * bx + by * by + bz * bz, 1e-300)
        h = min(max(h, 0.0), 1.0)
        dx, dy, dz = wx - h * bx, wy - h * by, wz - h * bz
        d2 = dx * dx + dy * dy + dz * dz
        if d2 < best:
            best = d2
    return best


@jit_kernel_py
def _first_clear_polyline(points: np.ndarray, centres: np.ndarray, thresholds: np.ndarray) -> int:
    for c in range(points.shape[0]):
        clear = True
        for n in range(centres.shape[0]):
            if polyline_dist2_point(points, c, centres[n, 0], centres[n, 1], centres[n, 2]) < thresholds[n] * thresholds[n]:
                clear = False
                break
        if clear:
            return c
    return -1


def first_clear_polyline(points: np.ndarray, centres: np.ndarray, thresholds: np.ndarray) -> int:
    """Index of the first polyline that keeps every centre at least its threshold away, else -1.

    ``points`` (C, M, 3), ``centres`` (N, 3), ``thresholds`` (N,) in m. Equivalent to
    ``np.flatnonzero((polyline_distance(points, centres) >= thresholds).all(axis=1))[0]`` but compiled
    and stopping at the first violation, which makes rejection sampling of scenarios cheap.
    """
    points, centres = _check_polylines(points, centres)
    thresholds = np.ascontiguousarray(thresholds, dtype=np.float64)
    if thresholds.shape != (centres.shape[0],):
        raise ValueError(f"thresholds must have shape ({centres.shape[0]},), got {thresholds.shape}")
    return int(_first_clear_polyline(points, centres, thresholds))
