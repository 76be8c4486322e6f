"""Reproduce the paper's section IV (figs. 4-7) with kinematics + PaperEKF + planner, and tabulate it.

``python -m cc_rl.experiments.reproduce [--out docs/reproduction] [--seed 0] [--steps-scale 1.0]``

A self-contained closed loop (not the Gymnasium env): the true arm is hidden; each step (40 Hz)
the controller computes ``u`` from the EKF estimate, the true arm moves ``q <- clip(q + dt u,
tendon limits)``, the tip sensor returns ``p_true(tip) + N(0, (5 mm)² I)``, and the EKF predicts with
the commanded ``u`` and updates with the reading. Parameters: Table I via the config defaults.

Experiments and the choices the paper leaves open
-------------------------------------------------
* fig4 — zero input. True arm bent (``kappa s`` ~ 0.5 rad), initial estimate uniform in the tendon
  limits; 5 s.
* fig5 — circular tip path of radius 20 mm at the height of a bend of ~0.4 rad, period 5 s, tracked by
  ``u = DLS(J(q_hat)) (dp_ref/dt + c (p_ref - p_hat))`` (inverse-Jacobian tracking on the estimate),
  saturated; 10 s.
* fig6 / fig7 — the arm starts straight, the goal (fixed) is the tip of a bend of 0.35 rad towards
  +x. A sphere of radius 5 mm moves at 0.04 m/s along -y, "in front of" the arm, starting 9 cm away,
  at the height of the goal tip (fig6, ``z = p_goal_z``) or of the mid-body (fig7, ``xi = 0.5`` of
  the goal pose). Its path passes ``x_offset`` in +x of the backbone point at that height, i.e.
  close enough that without avoidance the body (radius ``ArmConfig.body_radius_m`` = 15 mm) is hit.
  Offsets: 8 mm (fig6) and 16 mm (fig7); both collide without avoidance. A sweep (offsets 4-16 mm,
  eta 2e-6..2e-5) found that at mid-body height no variant avoids the obstacle for offsets <= 12 mm:
  a single constant-curvature segment holding its tip at the goal cannot move its middle far enough.
  The obstacle starts to move only after 1 s so that the EKF has converged (the paper's stated
  assumption) and the arm is near the goal.
* Variants: (a) no repulsion, (b) repulsion at the tip only, (c) whole-body PSPs (xi = 1, 2/3, 1/3)
  on the EKF estimate (the paper), (d) the same on the true state; each with Table I's
  ``eta = 2e-9`` and with a larger, clearly labelled ``eta`` (``TUNED_ETA``). All variants of a set-up
  share the same sensor-noise sequence.
* Clearance is measured on the TRUE body: min over 201 backbone points of the distance to the obstacle
  centre minus the obstacle radius minus the body radius (surface clearance, < 0 = collision); the
  backbone-centre-line distance (to the centre, no radii) is reported too.

Rise time (fig4/5): first time after which the max tendon error stays below 10% of its initial value,
and below 2 mm (absolute; the 10% threshold can lie below the steady-state noise floor).
Steady-state RMSE: over the last half of the run.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
from pathlib import Path
from typing import Callable, Dict, List, Optional, Tuple

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from cc_rl.cli import write_atomic, write_text_atomic  # noqa: E402
from cc_rl.config import ArmConfig, EKFConfig, PlannerConfig, SensorConfig  # noqa: E402
from cc_rl.reference import kinematics as kin  # noqa: E402
from cc_rl.reference.estimation import PaperEKF, config_jacobian, observability_rank  # noqa: E402
from cc_rl.reference.planner import dls_solve, planner_action  # noqa: E402

ARM = ArmConfig()
SENSOR = SensorConfig()
EKF = EKFConfig()
PAPER_PLANNER = PlannerConfig()
#: Larger repulsion gain (m^3/s), 1000x Table I: about 0.04 m/s of repulsion at 30 mm.
TUNED_ETA = 2e-6
OBSTACLE_RADIUS_M = 0.005
OBSTACLE_SPEED_M_S = 0.04
BODY_XI = np.linspace(0.0, 1.0, 201)
D = ARM.tendon_distance_m


# --------------------------------------------------------------------------------------------------
# IO helpers
# --------------------------------------------------------------------------------------------------
def _atomic_savefig(fig: plt.Figure, path: str) -> None:
    write_atomic(Path(path), lambda tmp: fig.savefig(tmp, dpi=110, format="png"))
    plt.close(fig)


# --------------------------------------------------------------------------------------------------
# Closed loop
# --------------------------------------------------------------------------------------------------
Controller = Callable[[int, np.ndarray, np.ndarray], np.ndarray]  # (step, q_hat, q_true) -> u


def run_loop(q_true0: np.ndarray, q_hat0: np.ndarray, controller: Controller, noise: np.ndarray) -> Dict[str, np.ndarray]:
    """Run ``len(noise)`` steps; returns arrays over steps 0..T (q_true, q_hat, y (NaN at 0), u)."""
    T = len(noise)
    f = PaperEKF(q_hat0, EKF, ARM.dt_s, D)
    q = q_true0.copy()
    qs, qh, ys, us = [q.copy()], [f.x], [np.full(3, np.nan)], []
    clipped = 0
    for t in range(T):
        u = controller(t, f.x, q)
        q_new = q + ARM.dt_s * u
        q = np.clip(q_new, ARM.tendon_min_m, ARM.tendon_max_m)
        clipped += int(np.any(q != q_new))
        y = kin.position(q, 1.0, D) + noise[t]
        f.predict(u)
        f.update(y)
        qs.append(q.copy())
        qh.append(f.x)
        ys.append(y)
        us.append(u)
    return {
        "q_true": np.array(qs),
        "q_hat": np.array(qh),
        "y": np.array(ys),
        "u": np.array(us),
        "clipped_steps": np.array(clipped),
    }


def estimation_stats(res: Dict[str, np.ndarray]) -> Dict[str, float]:
    """Rise time (s) and steady-state RMSE (m) of tendons and tip over the last half."""
    err = np.abs(res["q_hat"] - res["q_true"]).max(axis=1)
    n = len(err)

    def settle(threshold: float) -> float:
        # First time from which the error stays below the threshold (NaN if it never settles).
        above_idx = np.nonzero(err >= threshold)[0]
        idx = 0 if len(above_idx) == 0 else above_idx[-1] + 1
        return float(idx * ARM.dt_s) if idx < n else float("nan")

    h = slice(n // 2, n)
    e_q = res["q_hat"][h] - res["q_true"][h]
    p_hat = kin.position(res["q_hat"][h], 1.0, D)
    p_true = kin.position(res["q_true"][h], 1.0, D)
    return {
        "rise_time_10pct_s": settle(0.1 * err[0]),
        "rise_time_2mm_s": settle(2e-3),
        "initial_tendon_error_m": float(err[0]),
        "tendon_rmse_m": float(np.sqrt(np.mean(e_q**2))),
        "tip_rmse_m": float(np.sqrt(np.mean(np.sum((p_hat - p_true) ** 2, axis=1)))),
        "sensor_rmse_m": float(np.sqrt(np.mean(np.sum((res["y"][h] - p_true) ** 2, axis=1)))),
    }


# --------------------------------------------------------------------------------------------------
# Experiments
# --------------------------------------------------------------------------------------------------
def exp_zero_input(rng: np.random.Generator, steps: int) -> Dict[str, np.ndarray]:
    q_true = kin.config_to_tendons(0.5 / ARM.rest_length_m, rng.uniform(-np.pi, np.pi), ARM.rest_length_m, D)
    q_hat0 = rng.uniform(ARM.tendon_min_m, ARM.tendon_max_m, 3)
    noise = rng.normal(0.0, SENSOR.tip_noise_std_m, (steps, 3))
    return run_loop(q_true, q_hat0, lambda t, qh, qt: np.zeros(3), noise)


def circle_reference(t_s: np.ndarray, radius: float = 0.02, period_s: float = 5.0) -> Tuple[np.ndarray, np.ndarray]:
    """Circular tip path (m) and its velocity (m/s) at times ``t_s``, at the height of that bend."""
    # Height of the circle: the tip height of an arc whose tip is ``radius`` off the axis.
    th = 0.4
    z = ARM.rest_length_m * np.sin(th) / th
    w = 2 * np.pi / period_s
    p = np.stack([radius * np.cos(w * t_s), radius * np.sin(w * t_s), np.full_like(t_s, z)], axis=-1)
    v = np.stack([-radius * w * np.sin(w * t_s), radius * w * np.cos(w * t_s), np.zeros_like(t_s)], axis=-1)
    return p, v


def exp_circle(rng: np.random.Generator, steps: int) -> Dict[str, np.ndarray]:
    p0, _ = circle_reference(np.zeros(1))
    k0 = np.hypot(p0[0, 0], p0[0, 1])
    # Start on the circle's first point (the arc with th = 0.4 towards +x).
    q_true = kin.config_to_tendons(0.4 / ARM.rest_length_m, 0.0, ARM.rest_length_m, D)
    assert np.isfinite(k0)
    q_hat0 = rng.uniform(ARM.tendon_min_m, ARM.tendon_max_m, 3)
    noise = rng.normal(0.0, SENSOR.tip_noise_std_m, (steps, 3))
    c = PAPER_PLANNER.attraction_gain_1_s

    def ctrl(t: int, qh: np.ndarray, qt: np.ndarray) -> np.ndarray:
        p_ref, v_ref = circle_reference(np.array([(t + 1) * ARM.dt_s]))
        v = v_ref[0] + c * (p_ref[0] - kin.position(qh, 1.0, D))
        u = dls_solve(kin.jacobian(qh, 1.0, D), v, PAPER_PLANNER.damping)
        m = np.max(np.abs(u))
        return u * (ARM.max_tendon_speed_m_s / m) if m > ARM.max_tendon_speed_m_s else u

    res = run_loop(q_true, q_hat0, ctrl, noise)
    res["p_ref"] = circle_reference(np.arange(steps + 1) * ARM.dt_s)[0]
    return res


@dataclasses.dataclass(frozen=True)
class ObstacleSetup:
    name: str
    height_xi: Optional[float]  # None: tip height of the goal pose; else xi of the goal pose
    x_offset_m: float
    start_delay_s: float = 1.0
    start_distance_m: float = 0.09


SETUPS = (
    ObstacleSetup("fig6", None, 0.008),
    ObstacleSetup("fig7", 0.5, 0.016),
)
GOAL_BEND_RAD = 0.35


def goal_pose() -> Tuple[np.ndarray, np.ndarray]:
    """Goal tendon lengths and goal tip position (bend of GOAL_BEND_RAD towards +x)."""
    qg = kin.config_to_tendons(GOAL_BEND_RAD / ARM.rest_length_m, 0.0, ARM.rest_length_m, D)
    return qg, kin.position(qg, 1.0, D)


def obstacle_path(setup: ObstacleSetup, steps: int) -> np.ndarray:
    """Obstacle centre (m) at steps 0..steps, shape (steps+1, 3)."""
    qg, pg = goal_pose()
    anchor = pg if setup.height_xi is None else kin.position(qg, setup.height_xi, D)
    t = np.arange(steps + 1) * ARM.dt_s
    travelled = OBSTACLE_SPEED_M_S * np.clip(t - setup.start_delay_s, 0.0, None)
    y = setup.start_distance_m - travelled
    return np.stack([np.full_like(t, anchor[0] + setup.x_offset_m), y, np.full_like(t, anchor[2])], axis=-1)


def clearance(q_true: np.ndarray, obs: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """Surface clearance and backbone-centre distance (m) per step; q_true (T,3), obs (T,3)."""
    body = kin.position(q_true[:, None, :], BODY_XI, D)  # (T, 201, 3)
    centre = np.linalg.norm(body - obs[:, None, :], axis=-1).min(axis=1)
    return centre - OBSTACLE_RADIUS_M - ARM.body_radius_m, centre


VARIANTS = ("a_none", "b_tip_only", "c_whole_body_ekf", "d_whole_body_true")


def exp_obstacle(setup: ObstacleSetup, variant: str, eta: float, noise: np.ndarray, q_hat0: np.ndarray) -> Dict[str, np.ndarray]:
    steps = len(noise)
    obs = obstacle_path(setup, steps)
    _, pg = goal_pose()
    q_true0 = np.full(3, ARM.rest_length_m)
    pl = dataclasses.replace(
        PAPER_PLANNER,
        repulsion_gain=0.0 if variant == "a_none" else eta,
        whole_body=variant != "b_tip_only",
    )
    use_true = variant == "d_whole_body_true"
    present = np.array([True])

    def ctrl(t: int, qh: np.ndarray, qt: np.ndarray) -> np.ndarray:
        return planner_action(qt if use_true else qh, pg, obs[t][None], present, pl, ARM)

    res = run_loop(q_true0, q_hat0, ctrl, noise)
    res["obs"] = obs
    res["clearance"], res["centre_dist"] = clearance(res["q_true"], obs)
    res["tip_goal_err"] = np.linalg.norm(kin.position(res["q_true"], 1.0, D) - pg, axis=1)
    return res


# --------------------------------------------------------------------------------------------------
# Figures
# --------------------------------------------------------------------------------------------------
def _time(n: int) -> np.ndarray:
    return np.arange(n) * ARM.dt_s


def plot_estimation(res: Dict[str, np.ndarray], title: str, path: str) -> None:
    t = _time(len(res["q_true"]))
    p_hat = kin.position(res["q_hat"], 1.0, D)
    fig, ax = plt.subplots(2, 3, figsize=(12, 6), sharex=True)
    for i in range(3):
        ax[0, i].plot(t, res["q_true"][:, i] * 1e3, "r", label="true")
        ax[0, i].plot(t, res["q_hat"][:, i] * 1e3, "b", label="EKF")
        ax[0, i].set_ylabel(f"l{i + 1} (mm)")
        ax[1, i].plot(t, res["y"][:, i] * 1e3, "r", lw=0.6, label="measured (true + noise)")
        ax[1, i].plot(t, p_hat[:, i] * 1e3, "b", label="EKF")
        if "p_ref" in res:
            ax[1, i].plot(t, res["p_ref"][:, i] * 1e3, "k--", lw=0.8, label="reference")
        ax[1, i].set_ylabel(f"tip {'xyz'[i]} (mm)")
        ax[1, i].set_xlabel("t (s)")
        lo, hi = np.percentile(res["q_true"][:, i] * 1e3, [0, 100])
        ax[0, i].set_ylim(lo - 10, hi + 10)
    ax[0, 0].legend(fontsize=8)
    ax[1, 0].legend(fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    _atomic_savefig(fig, path)


def _draw_arm(ax: plt.Axes, q: np.ndarray, color: str, alpha: float) -> None:
    b = kin.position(q, BODY_XI, D) * 1e3
    ax.plot(b[:, 0], b[:, 1], b[:, 2], color=color, alpha=alpha, lw=2)


def plot_obstacle(runs: Dict[str, Dict[str, np.ndarray]], setup: ObstacleSetup, path: str) -> None:
    shown = [("a_none", "tuned"), ("c_whole_body_ekf", "paper"), ("c_whole_body_ekf", "tuned"), ("d_whole_body_true", "tuned")]
    fig = plt.figure(figsize=(16, 8))
    for k, (v, e) in enumerate(shown):
        r = runs[f"{v}|{e}"]
        ax = fig.add_subplot(2, 4, k + 1, projection="3d")
        n = len(r["q_true"])
        i_min = int(np.argmin(r["clearance"]))
        for i in np.linspace(0, n - 1, 6).astype(int):
            _draw_arm(ax, r["q_true"][i], "0.6", 0.5)
        _draw_arm(ax, r["q_true"][i_min], "b", 1.0)
        _draw_arm(ax, r["q_hat"][i_min], "c", 0.8)
        o = r["obs"] * 1e3
        ax.plot(o[:, 0], o[:, 1], o[:, 2], "k:", lw=1)
        ax.scatter(*o[i_min], color="k", s=60)
        _, pg = goal_pose()
        ax.scatter(*(pg * 1e3), color="r", s=30)
        ax.set_title(f"{v} ({e} eta)\nmin clearance {r['clearance'].min() * 1e3:.1f} mm", fontsize=9)
        ax.set_xlabel("x (mm)")
        ax.set_ylabel("y (mm)")
        ax.set_zlabel("z (mm)")
        ax.set_xlim(-40, 60)
        ax.set_ylim(-60, 90)
        ax.set_zlim(0, 110)
    for j, e in enumerate(("paper", "tuned")):
        ax = fig.add_subplot(2, 2, 3 + j)
        for v in VARIANTS:
            r = runs[f"{v}|{e}"]
            ax.plot(_time(len(r["clearance"])), r["clearance"] * 1e3, label=v)
        ax.axhline(0, color="k", lw=0.8)
        ax.set_xlabel("t (s)")
        ax.set_ylabel("surface clearance, true body (mm)")
        ax.set_title(f"{e} eta = {runs[f'c_whole_body_ekf|{e}']['eta']:.0e}")
        ax.legend(fontsize=8)
    fig.suptitle(
        f"{setup.name}: obstacle r = 5 mm at 0.04 m/s, crossing at "
        f"{'tip' if setup.height_xi is None else 'mid-body'} height (blue: true arm at min clearance, cyan: EKF)"
    )
    fig.tight_layout()
    _atomic_savefig(fig, path)


# --------------------------------------------------------------------------------------------------
# Main
# --------------------------------------------------------------------------------------------------
def _mm(x: float) -> str:
    return f"{x * 1e3:.2f}"


def main(argv: Optional[List[str]] = None) -> Dict[str, object]:
    ap = argparse.ArgumentParser(
        prog="python -m cc_rl.experiments.reproduce",
        description=__doc__.splitlines()[0],
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    ap.add_argument("--out", default="runs/reproduction", help="folder of the report and figures (the published copy: docs/reproduction)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the episodes")
    ap.add_argument("--steps-scale", type=float, default=1.0, help="shorten runs (smoke tests)")
    args = ap.parse_args(argv)
    if not np.isfinite(args.steps_scale) or args.steps_scale <= 0:
        raise ValueError(f"--steps-scale must be > 0, got {args.steps_scale}")
    os.makedirs(args.out, exist_ok=True)
    rng = np.random.default_rng(args.seed)

    def n(steps: int) -> int:
        return max(4, int(round(steps * args.steps_scale)))

    print("fig4: zero input ...", flush=True)
    r4 = exp_zero_input(rng, n(200))
    s4 = estimation_stats(r4)
    plot_estimation(r4, "fig4: zero input from a random initial estimate", os.path.join(args.out, "fig4_zero_input.png"))
    print("fig5: circular path ...", flush=True)
    r5 = exp_circle(rng, n(400))
    s5 = estimation_stats(r5)
    plot_estimation(r5, "fig5: circular tip path by inverse Jacobian on the estimate", os.path.join(args.out, "fig5_circle.png"))

    table: Dict[str, Dict[str, Dict[str, float]]] = {}
    for setup in SETUPS:
        print(f"{setup.name}: obstacle runs ...", flush=True)
        steps = n(200)
        srng = np.random.default_rng([args.seed, 6 if setup.name == "fig6" else 7])
        noise = srng.normal(0.0, SENSOR.tip_noise_std_m, (steps, 3))
        q_hat0 = np.full(3, ARM.rest_length_m) + srng.uniform(-0.01, 0.01, 3)
        runs: Dict[str, Dict[str, np.ndarray]] = {}
        for e_name, eta in (("paper", PAPER_PLANNER.repulsion_gain), ("tuned", TUNED_ETA)):
            for v in VARIANTS:
                r = exp_obstacle(setup, v, eta, noise, q_hat0)
                r["eta"] = np.array(eta)
                runs[f"{v}|{e_name}"] = r
                print(f"  {v:20s} eta={eta:.0e}: min clearance {_mm(r['clearance'].min())} mm", flush=True)
        table[setup.name] = {
            k: {
                "eta": float(r["eta"]),
                "min_clearance_m": float(r["clearance"].min()),
                "min_centre_dist_m": float(r["centre_dist"].min()),
                "final_tip_err_m": float(r["tip_goal_err"][-1]),
                "clipped_steps": int(r["clipped_steps"]),
            }
            for k, r in runs.items()
        }
        plot_obstacle(runs, setup, os.path.join(args.out, f"{setup.name}_obstacle_{'tip' if setup.height_xi is None else 'mid'}.png"))

    md = _results_markdown(s4, s5, table, args.seed)
    write_text_atomic(os.path.join(args.out, "results.md"), md)
    print(md)
    return {"fig4": s4, "fig5": s5, "obstacles": table}


def _results_markdown(s4: Dict[str, float], s5: Dict[str, float], table: Dict[str, Dict[str, Dict[str, float]]], seed: int) -> str:
    L = [
        "# Reproduction of Ataka et al. 2016, section IV",
        "",
        f"Generated by `python -m cc_rl.experiments.reproduce --seed {seed}` (see the module docstring for every choice).",
        "Table I parameters, sensor sigma 5 mm, 40 Hz. Lengths in mm.",
        "",
        "## EKF (figs. 4, 5)",
        "",
        "| experiment | initial tendon error (mm) | rise time 10% (s) | rise time 2 mm (s) | tendon RMSE (mm) | tip RMSE (mm) | "
        "raw sensor RMSE (mm) |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, s in (("fig4 zero input", s4), ("fig5 circle", s5)):
        L.append(
            f"| {name} | {_mm(s['initial_tendon_error_m'])} | {s['rise_time_10pct_s']:.3f} | {s['rise_time_2mm_s']:.3f} | "
            f"{_mm(s['tendon_rmse_m'])} | "
            f"{_mm(s['tip_rmse_m'])} | {_mm(s['sensor_rmse_m'])} |"
        )
    L += [
        "",
        "Rise time: first time after which the max tendon error stays below 10% of its initial value / below 2 mm "
        "(nan: never within the run). "
        "RMSE over the second half of the run (tip RMSE is the 3-D error norm).",
        "",
        "## Obstacle avoidance (figs. 6, 7)",
        "",
        f"Clearance on the TRUE body: min over time of (distance from the obstacle centre to the backbone) - "
        f"obstacle radius ({OBSTACLE_RADIUS_M * 1e3:.0f} mm) - body radius ({ARM.body_radius_m * 1e3:.0f} mm); "
        "negative = collision. Centre distance: min distance from the obstacle centre to the backbone line.",
        "",
        "| set-up | variant | eta (m^3/s) | min clearance (mm) | min centre distance (mm) | final tip-goal error (mm) | steps "
        "at tendon limit |",
        "|---|---|---|---|---|---|---|",
    ]
    for setup, rows in table.items():
        for k, r in rows.items():
            v, e = k.split("|")
            L.append(
                f"| {setup} | {v} | {r['eta']:.0e} ({e}) | {_mm(r['min_clearance_m'])} | {_mm(r['min_centre_dist_m'])} | "
                f"{_mm(r['final_tip_err_m'])} | {r['clipped_steps']} |"
            )
    q_s = np.full(3, ARM.rest_length_m)
    sv = np.linalg.svd(kin.jacobian(q_s, 1.0, D), compute_uv=False)
    L += [
        "",
        "## Observability at the straight arm (paper Proposition 1)",
        "",
        f"- rank of O = [J; J; J] with J = dp/dq at l1 = l2 = l3 = {ARM.rest_length_m * 1e3:.0f} mm: "
        f"{observability_rank(q_s, D)} (singular values of J: {', '.join(f'{x:.4f}' for x in sv)}).",
        f"- rank of the configuration-space factor Jk (eq. 10) at kappa = 0: "
        f"{np.linalg.matrix_rank(config_jacobian(0.0, 0.0, ARM.rest_length_m))} (dp/dphi = 0), "
        f"and {np.linalg.matrix_rank(config_jacobian(5.0, 0.0, ARM.rest_length_m))} at kappa = 5 /m.",
        "- So the rank loss claimed by Proposition 1 belongs to the (kappa, phi, s) parametrisation, whose Jq is "
        "unbounded at kappa = 0; the tendon-space model the EKF uses stays observable there.",
    ]
    L += ["", "## Findings (computed from the table above)", ""]
    for setup, rows in table.items():
        base = rows["a_none|paper"]["min_clearance_m"]
        for e in ("paper", "tuned"):
            eta = rows[f"c_whole_body_ekf|{e}"]["eta"]
            ok = [v for v in VARIANTS if rows[f"{v}|{e}"]["min_clearance_m"] > 0.0]
            gain = max(rows[f"{v}|{e}"]["min_clearance_m"] - base for v in VARIANTS)
            L.append(
                f"- {setup}, {e} eta = {eta:.0e}: collision-free variants: {', '.join(ok) if ok else 'none'}; "
                f"best clearance gain over no avoidance {_mm(gain)} mm."
            )
    L.append(
        "- Table I's eta = 2e-9 gives a repulsive speed of eta (1/rho - 1/rho0) / rho^2 = "
        f"{2e-9 * (1 / 0.02 - 1 / 0.065) / 0.02**2 * 1e3:.3f} mm/s at rho = 20 mm, against an attractive gain of "
        "c = 2 /s: it cannot move the arm before the surfaces touch."
    )
    return "\n".join(L) + "\n"


if __name__ == "__main__":
    main()
