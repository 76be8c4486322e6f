"""rgb_array frames of the arm, its estimate, the obstacles and the goal (matplotlib Agg, headless).

Two orthographic views side by side: side (x-z) and top (x-y), base frame, metres. The true body is
a solid thick line (its width is not to scale), the EKF estimate a dashed line, the PSPs (estimated)
hollow markers, obstacles filled circles of their true radius (to scale), the goal a red dot; a legend
names them, and an optional one-line readout (the env's: time, true clearance, tip error) sits at the
bottom of the frame.

:class:`Renderer` keeps one figure and updates artists between calls (a few ms per frame);
:func:`render_frame` is a one-shot convenience. :class:`HumanViewer` shows frames in an interactive
window; pyplot is imported only when it is first used, so nothing here needs a display otherwise.
"""

from __future__ import annotations

import warnings
from typing import Any, List, Optional

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Circle

from cc_rl.config import ArmConfig
from cc_rl.reference import kinematics

_N_BACKBONE = 41
_TRUE_COLOUR, _EST_COLOUR, _OBS_COLOUR = "#1f4e9c", "#f28e2b", "#333333"


def _vec(name: str, x: Any, shape: tuple) -> np.ndarray:
    a = np.asarray(x, dtype=np.float64)
    if a.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {a.shape}")
    return a


class Renderer:
    """Reusable Agg renderer producing ``(height, width, 3)`` uint8 frames."""

    def __init__(self, arm: ArmConfig, width: int = 480, height: int = 480, extent_m: float = 0.10) -> None:
        """``extent_m``: half-width of each view (m); the side view spans z in [-0.02, 2 extent - 0.02]."""
        if not isinstance(arm, ArmConfig):
            raise ValueError(f"arm must be an ArmConfig, got {type(arm).__name__}")
        for n, v in (("width", width), ("height", height)):
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or not 16 <= v <= 4096:
                raise ValueError(f"{n} must be an int in [16, 4096] pixels, got {v!r}")
        self.arm, self.width, self.height = arm, int(width), int(height)
        dpi = 100.0
        self._fig = Figure(figsize=(self.width / dpi, self.height / dpi), dpi=dpi)
        self._canvas = FigureCanvasAgg(self._fig)
        e = extent_m
        self._ax_side = self._fig.add_axes((0.02, 0.08, 0.47, 0.84))
        self._ax_top = self._fig.add_axes((0.51, 0.08, 0.47, 0.84))
        self._ax_side.set(xlim=(-e, e), ylim=(-0.02, 2 * e - 0.02), aspect="equal", title="side (x-z)")
        self._ax_top.set(xlim=(-e, e), ylim=(-e, e), aspect="equal", title="top (x-y)")
        self._xy = {}  # per view: which coordinates are plotted
        self._lines: dict = {}
        for ax, (i, j) in ((self._ax_side, (0, 2)), (self._ax_top, (0, 1))):
            ax.set_xticks([])
            ax.set_yticks([])
            ax.title.set_fontsize(8)
            ax.axhline(0.0, color="#bbbbbb", lw=0.8, zorder=0) if ax is self._ax_side else None
            (true_line,) = ax.plot([], [], "-", color=_TRUE_COLOUR, lw=6, solid_capstyle="round", zorder=2)
            (est_line,) = ax.plot([], [], "--", color=_EST_COLOUR, lw=2, zorder=3)
            (psp,) = ax.plot([], [], "o", mfc="none", mec=_EST_COLOUR, ms=6, mew=1.5, zorder=4)
            (goal,) = ax.plot([], [], "o", color="red", ms=7, zorder=5)
            ax.plot([0.0], [0.0], "ks", ms=6, zorder=1)  # the fixed base
            self._lines[id(ax)] = (true_line, est_line, psp, goal)
            self._xy[id(ax)] = (i, j)
        self._circles: List[List[Circle]] = [[], []]
        true_line, est_line, psp, goal = self._lines[id(self._ax_side)]
        marker = Line2D([], [], marker="o", ls="none", color=_OBS_COLOUR, alpha=0.85, ms=7)
        self._fig.legend(
            [true_line, est_line, psp, marker, goal],
            ["true body", "EKF estimate", "PSPs (estimated)", "obstacle", "goal"],
            loc="upper center",
            ncol=5,
            fontsize=6,
            frameon=False,
            handlelength=1.6,
            columnspacing=1.0,
        )
        self._readout = self._fig.text(0.5, 0.02, "", ha="center", va="bottom", fontsize=8, family="monospace")

    def _set_circles(self, view: int, ax: Any, centres: np.ndarray, radii: np.ndarray, coords: tuple) -> None:
        pool = self._circles[view]
        while len(pool) < len(radii):
            c = Circle((0.0, 0.0), 0.0, color=_OBS_COLOUR, alpha=0.85, zorder=6)
            ax.add_patch(c)
            pool.append(c)
        for k, c in enumerate(pool):
            if k < len(radii):
                c.set_center((centres[k, coords[0]], centres[k, coords[1]]))
                c.set_radius(radii[k])
                c.set_visible(True)
            else:
                c.set_visible(False)

    def render(
        self,
        q_true: np.ndarray,
        q_hat: Optional[np.ndarray],
        psp_hat: Optional[np.ndarray],
        obstacle_pos: np.ndarray,
        obstacle_radius: np.ndarray,
        obstacle_present: np.ndarray,
        goal: np.ndarray,
        true_tendon_distance_m: Optional[float] = None,
        true_length_scale: float = 1.0,
        readout: str = "",
    ) -> np.ndarray:
        """One frame, ``(height, width, 3)`` uint8; ``readout``: the text line at the bottom.

        ``q_true``, ``q_hat`` (3,) tendon lengths (m; ``q_hat`` None -> no estimate drawn), ``psp_hat``
        (n, 3) m or None, ``obstacle_pos`` (K, 3) m, ``obstacle_radius`` (K,) m, ``obstacle_present``
        (K,) bool, ``goal`` (3,) m. The true body uses ``true_tendon_distance_m`` (default the arm's d)
        and ``true_length_scale`` (EpisodeSpec mismatch); the estimate uses the nominal model.
        """
        q_true = _vec("q_true", q_true, (3,))
        goal = _vec("goal", goal, (3,))
        obstacle_pos = np.asarray(obstacle_pos, dtype=np.float64).reshape(-1, 3)
        K = obstacle_pos.shape[0]
        obstacle_radius = _vec("obstacle_radius", obstacle_radius, (K,))
        present = np.asarray(obstacle_present, dtype=bool)
        if present.shape != (K,):
            raise ValueError(f"obstacle_present must have shape ({K},), got {present.shape}")
        xi = np.linspace(0.0, 1.0, _N_BACKBONE)
        d_true = self.arm.tendon_distance_m if true_tendon_distance_m is None else float(true_tendon_distance_m)
        body = kinematics.position(q_true * true_length_scale, xi, d_true)
        est = None if q_hat is None else kinematics.position(_vec("q_hat", q_hat, (3,)), xi, self.arm.tendon_distance_m)
        return self.render_polylines(body, est, psp_hat, obstacle_pos, obstacle_radius, present, goal, readout)

    def render_polylines(
        self,
        body: np.ndarray,
        est: Optional[np.ndarray],
        psp_hat: Optional[np.ndarray],
        obstacle_pos: np.ndarray,
        obstacle_radius: np.ndarray,
        present: np.ndarray,
        goal: np.ndarray,
        readout: str = "",
    ) -> np.ndarray:
        """One frame from the backbones already computed: ``body`` (M, 3) the true one, ``est`` (M', 3)
        the estimated one or None (m), the rest as :meth:`render` (any arm: the multi-segment env's too)."""
        psp = None if psp_hat is None else np.asarray(psp_hat, dtype=np.float64).reshape(-1, 3)
        for view, ax in enumerate((self._ax_side, self._ax_top)):
            i, j = self._xy[id(ax)]
            true_line, est_line, psp_m, goal_m = self._lines[id(ax)]
            true_line.set_data(body[:, i], body[:, j])
            est_line.set_data(*(([], []) if est is None else (est[:, i], est[:, j])))
            psp_m.set_data(*(([], []) if psp is None else (psp[:, i], psp[:, j])))
            goal_m.set_data([goal[i]], [goal[j]])
            self._set_circles(view, ax, obstacle_pos[present], obstacle_radius[present], (i, j))
        self._readout.set_text(str(readout))
        self._canvas.draw()
        buf = np.asarray(self._canvas.buffer_rgba())
        frame = np.ascontiguousarray(buf[..., :3])
        if frame.shape[:2] != (self.height, self.width):  # rounding of figure size: pad/crop to exact
            out = np.full((self.height, self.width, 3), 255, dtype=np.uint8)
            h, w = min(self.height, frame.shape[0]), min(self.width, frame.shape[1])
            out[:h, :w] = frame[:h, :w]
            frame = out
        return frame

    def close(self) -> None:
        """Release the figure."""
        self._fig.clear()
        self._circles = [[], []]


def render_frame(
    q_true: np.ndarray,
    q_hat: Optional[np.ndarray],
    psp_hat: Optional[np.ndarray],
    obstacle_pos: np.ndarray,
    obstacle_radius: np.ndarray,
    obstacle_present: np.ndarray,
    goal: np.ndarray,
    arm: ArmConfig,
    width: int = 480,
    height: int = 480,
) -> np.ndarray:
    """One-shot frame ``(height, width, 3)`` uint8 (builds a :class:`Renderer`; reuse one for speed)."""
    r = Renderer(arm, width, height)
    try:
        return r.render(q_true, q_hat, psp_hat, obstacle_pos, obstacle_radius, obstacle_present, goal)
    finally:
        r.close()


class HumanViewer:
    """Show frames in an interactive matplotlib window (``render_mode="human"``).

    pyplot is imported on the first :meth:`show`; on a headless machine (non-interactive backend) it
    warns once and does nothing instead of failing.
    """

    def __init__(self, pause_s: float = 0.001) -> None:
        self.pause_s = pause_s
        self._plt: Any = None
        self._img: Any = None
        self._disabled = False

    def show(self, frame: np.ndarray) -> None:
        """Display ``frame`` (H, W, 3) uint8."""
        if self._disabled:
            return
        if self._plt is None:
            try:
                import matplotlib
                import matplotlib.pyplot as plt

                if matplotlib.get_backend().lower() in ("agg", "pdf", "ps", "svg", "cairo", "template"):
                    raise RuntimeError(f"non-interactive matplotlib backend {matplotlib.get_backend()!r}")
                plt.ion()
                self._plt = plt
                fig = plt.figure("cc_rl")
                self._img = fig.add_subplot(111).imshow(frame)
                fig.axes[0].set_axis_off()
            except Exception as e:  # noqa: BLE001 -- any display failure must not kill the episode
                warnings.warn(f"human rendering unavailable ({e}); frames are not shown", RuntimeWarning, stacklevel=2)
                self._disabled = True
                return
        self._img.set_data(frame)
        self._plt.pause(self.pause_s)

    def close(self) -> None:
        """Close the window if one was opened."""
        if self._plt is not None:
            self._plt.close("cc_rl")
            self._plt = None
