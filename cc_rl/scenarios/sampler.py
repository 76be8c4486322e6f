"""Sampling episodes of one scenario: :class:`EpisodeSampler` (the compiled sampler with the reference as
its exact fallback), :func:`sample_episode`, :func:`avoidance_certificate`, and ``python -m cc_rl.scenarios``."""

from __future__ import annotations

import dataclasses
import sys
import time
from typing import Any, Dict, Optional, Tuple

import numpy as np

from cc_rl import _pcg64
from cc_rl._nb.layouts import (
    F_D,
    F_GOAL,
    F_Q0,
    F_QGOAL,
    F_QHAT0,
    F_RAD,
    F_S,
    N_SP,
    SCENARIO,
    SP_RETRIES,
    pack_into,
)
from cc_rl.config import ArmConfig, SensorConfig
from cc_rl.scenarios import compiled
from cc_rl.scenarios.compiled import (
    BOX_TOO_SMALL,
    EXHAUSTED,
    OK,
    REASONS,
    UNDECIDED,
    UNDECIDED_CERT,
    candidate_bodies,
    certificate_fast,
    sample_nb,
    xi_grid,
)
from cc_rl.scenarios.reference import candidate_grid, certificate_reference, reference_sample
from cc_rl.scenarios.schema import N_AVOID_POINTS, N_BODY_POINTS, SCENARIOS, EpisodeSpec, Scenario, load_scenario, resolve_sensor

#: Draws per kernel call when ``max_retries`` is larger: between calls the sampler reports its progress.
_RETRY_CHUNK = 1_000
_PROGRESS_AFTER_S = 2.0


class EpisodeSampler:
    """One scenario compiled for the sampling kernel, for fixed arm, sensor, T and K.

    ``sample(rng)`` is :func:`sample_episode` (same episode, same rng state afterwards) without the
    per-call set-up; :meth:`draw` gives the kernel's raw arrays (what BatchSim loads directly)."""

    def __init__(self, scenario: Scenario, arm: ArmConfig, sensor: Optional[SensorConfig], max_steps: int, max_obstacles: int = 3) -> None:
        sensor = _check_sampler_args(scenario, arm, sensor, max_steps, max_obstacles)
        self.scenario, self.arm, self.sensor = scenario, arm, sensor
        self.T, self.K = int(max_steps), int(max_obstacles)
        self.params = self._params()
        self.grid = np.ascontiguousarray(candidate_grid(arm, 125))
        self.grid_bodies, self.grid_spheres = candidate_bodies(arm, arm.tendon_distance_m, 1.0)
        self.xi_body, self.xi_avoid = xi_grid(N_BODY_POINTS), xi_grid(N_AVOID_POINTS)
        self.t = np.arange(self.T + 1, dtype=np.float64) * arm.dt_s
        self.native_next64 = _pcg64.native_next64_address()  # 0: numba's own (same numbers, slower)

    def _params(self) -> np.ndarray:
        return pack_into(np.zeros(N_SP), SCENARIO, {"scenario": self.scenario, "arm": self.arm, "sensor": self.sensor})

    @property
    def kernel_args(self) -> Tuple[Any, ...]:
        """The arguments of the compiled sampler after ``(rng, ...)`` minus ``T, K``: ``(params, grid,
        grid_bodies, grid_spheres, xi_body, xi_avoid, t, guard, native_next64)`` (what
        :func:`cc_rl.envs.core.sample_and_load` takes; the guard read now)."""
        return (
            self.params,
            self.grid,
            self.grid_bodies,
            self.grid_spheres,
            self.xi_body,
            self.xi_avoid,
            self.t,
            compiled.GUARD_M,
            self.native_next64,
        )

    def draw_into(self, sim: Any, i: int, rng: Any) -> int:
        """Draw arm ``i``'s next episode from ``rng`` straight into ``sim`` (a BatchSim for this T and K):
        :meth:`cc_rl.envs.batch_sim.BatchSim.load_sampled`, whose status it returns."""
        return sim.load_sampled(i, rng, self)

    def draw(self, rng: np.random.Generator) -> Tuple[int, Tuple[np.ndarray, ...]]:
        """The kernel's ``(status, (f, pos, vel, tip_noise, missing, pos_noise, vel_noise, counts))``."""
        params, *rest = self.kernel_args
        out = sample_nb(rng, params, self.T, self.K, *rest)
        return out[0], out[1:]

    def sample_with_stats(self, rng: np.random.Generator) -> Tuple[EpisodeSpec, Dict[str, Any]]:
        """As :func:`sample_episode_with_stats`. With more than ``_RETRY_CHUNK`` retries the draws run in
        chunks (the same stream: a chunk goes on where the last one stopped), and after
        ``_PROGRESS_AFTER_S`` seconds each failed chunk prints a progress line to stderr."""
        total = self.scenario.max_retries
        done, counts_sum, t0 = 0, np.zeros(len(REASONS), dtype=np.int64), time.monotonic()
        sp = self.params
        try:
            while True:
                chunk = min(_RETRY_CHUNK, total - done)
                sp[SP_RETRIES] = chunk
                state = rng.bit_generator.state
                status, (f, pos, vel, tn, miss, pn, vn, counts) = self.draw(rng)
                if status != EXHAUSTED or done + chunk >= total:
                    break
                done, counts_sum = done + chunk, counts_sum + counts
                if time.monotonic() - t0 > _PROGRESS_AFTER_S:
                    print(
                        f"cc_rl: scenario {self.scenario.name!r}: {done}/{total} draws rejected so far "
                        f"({dict(zip(REASONS, counts_sum.tolist()))})",
                        file=sys.stderr,
                        flush=True,
                    )
        finally:
            sp[SP_RETRIES] = total
        counts = counts + counts_sum
        rejections = {REASONS[j]: int(c) for j, c in enumerate(counts) if c}
        if status == OK:
            K = self.K
            spec = EpisodeSpec(
                q_true0=f[F_Q0 : F_Q0 + 3].copy(),
                q_hat0=f[F_QHAT0 : F_QHAT0 + 3].copy(),
                goal=f[F_GOAL : F_GOAL + 3].copy(),
                obstacle_radius=f[F_RAD : F_RAD + K].copy(),
                obstacle_present=f[F_RAD + K : F_RAD + 2 * K] > 0.5,
                obstacle_pos=pos,
                obstacle_vel=vel,
                tip_noise=tn,
                reading_missing=miss,
                obstacle_pos_noise=pn,
                obstacle_vel_noise=vn,
                true_tendon_distance_m=float(f[F_D]),
                true_length_scale=float(f[F_S]),
                certificate_q=f[F_RAD + 2 * K : F_RAD + 2 * K + 3].copy(),
            )
            return spec, {"rejections": rejections, "q_goal": f[F_QGOAL : F_QGOAL + 3].copy()}
        if status == BOX_TOO_SMALL:
            ob = self.scenario.obstacles
            raise ValueError(f"bounce box {ob.box_min_m}..{ob.box_max_m} is too small for radius up to {ob.radius_m[1]} m")
        if status == UNDECIDED:  # rare: replay this chunk's draws with the reference code
            rng.bit_generator.state = state
            sc = dataclasses.replace(self.scenario, max_retries=total - done) if done else self.scenario
            try:
                spec, extras = reference_sample(rng, sc, self.arm, self.sensor, self.T, self.K)
            except RuntimeError as e:  # exhausted in the last chunk: say so for all the draws
                raise RuntimeError(
                    f"scenario {self.scenario.name!r}: no acceptable episode in {total} draws "
                    f"({done} in earlier chunks, rejections {dict(zip(REASONS, counts_sum.tolist()))}); {e}"
                ) from None
            for j, c in enumerate(counts_sum.tolist()):
                if c:
                    extras["rejections"][REASONS[j]] = extras["rejections"].get(REASONS[j], 0) + c
            return spec, extras
        raise RuntimeError(f"scenario {self.scenario.name!r}: no acceptable episode in {total} draws; rejections {rejections}")

    def sample(self, rng: np.random.Generator) -> EpisodeSpec:
        return self.sample_with_stats(rng)[0]


def sample_episode_with_stats(
    rng: np.random.Generator,
    scenario: Scenario,
    arm: ArmConfig,
    sensor: Optional[SensorConfig] = None,
    max_steps: Optional[int] = None,
    max_obstacles: int = 3,
) -> Tuple[EpisodeSpec, Dict[str, Any]]:
    """As :func:`sample_episode`, also returning ``{"rejections": {reason: count}, "q_goal": (3,)}``."""
    if not isinstance(rng, np.random.Generator):
        raise ValueError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
    return EpisodeSampler(scenario, arm, sensor, max_steps, max_obstacles).sample_with_stats(rng)  # type: ignore[arg-type]  # None: refused there, named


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
        raise ValueError(
            f"scenario {scenario.name!r} obstacles.count max {scenario.obstacles.count[1]} exceeds max_obstacles={max_obstacles}"
        )
    lo, hi = arm.tendon_min_m, arm.tendon_max_m
    for field, spec in (("start", scenario.start), ("goal", scenario.goal)):
        # a fixed configuration outside the limits would be clipped silently (a file in mm puts start
        # and goal at the same clipped corner): refuse it, naming the field, the value and the limits
        if spec.mode == "fixed" and spec.q_m is not None and not all(lo <= v <= hi for v in spec.q_m):  # (fixed: q_m is set)
            raise ValueError(
                f"scenario {scenario.name!r} field {field}.q_m = {list(spec.q_m)} lies outside the arm's tendon limits [{lo}, {hi}] m"
            )
    sensor = resolve_sensor(scenario) if sensor is None else sensor
    if not isinstance(sensor, SensorConfig):
        raise ValueError(f"sensor must be a SensorConfig or None, got {type(sensor).__name__}")
    return sensor


def sample_episode(
    rng: np.random.Generator,
    scenario: Scenario,
    arm: ArmConfig,
    sensor: Optional[SensorConfig] = None,
    max_steps: Optional[int] = None,
    max_obstacles: int = 3,
) -> EpisodeSpec:
    """Draw one episode from ``rng`` (all randomness; deterministic) -> :class:`EpisodeSpec`.

    ``sensor`` is used verbatim (build it with :func:`resolve_sensor`; None -> the scenario's; the
    initial estimate follows ``scenario.estimate``, so no EKF config is needed); ``max_steps`` = T
    (required, pass by keyword), ``max_obstacles`` = K slots. Rejected draws are
    redrawn up to ``scenario.max_retries`` times, then RuntimeError.
    """
    return sample_episode_with_stats(rng, scenario, arm, sensor, max_steps, max_obstacles)[0]


def avoidance_certificate(
    spec: EpisodeSpec, arm: ArmConfig, n_samples: int = 125, margin_m: float = 0.003, spacing_m: float = 0.002
) -> Optional[np.ndarray]:
    fast = certificate_fast(spec, arm, margin_m, n_samples, spacing_m)
    if fast is UNDECIDED_CERT:
        return certificate_reference(spec, arm, n_samples, margin_m, spacing_m)
    return fast


avoidance_certificate.__doc__ = (
    (certificate_reference.__doc__ or "")
    + """
    Evaluated with compiled kernels; a value within 1e-10 m of a threshold falls back to the plain
    numpy reference, so the answer is the reference's exactly.
    """
)


def is_avoidable(spec: EpisodeSpec, arm: ArmConfig, n_samples: int = 125, margin_m: float = 0.003, spacing_m: float = 0.002) -> bool:
    """True if ``spec`` has an avoidability certificate (:func:`avoidance_certificate`)."""
    return avoidance_certificate(spec, arm, n_samples, margin_m, spacing_m) is not None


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


def main(argv: Optional[Any] = None) -> int:
    import argparse

    ap = argparse.ArgumentParser(
        prog="python -m cc_rl.scenarios", description="How many statically avoidable episodes the motor limit makes unavoidable."
    )
    ap.add_argument("--episodes", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    arm = ArmConfig()
    cases = [(n, load_scenario(n)) for n in SCENARIOS]
    cases.append(
        (
            "random, spheres at 0.2-0.3 m/s",
            load_scenario("random", {"obstacles.speed_m_s": [0.2, 0.3], "obstacles.crossing_time_s": [0.3, 2.0]}),
        )
    )
    print("| scenario | episodes a static check accepts | without a motor-limited certificate |\n|---|---|---|")
    for label, sc in cases:
        r = motor_limit_effect(sc, arm, args.episodes, args.seed)
        print(
            f"| {label} | {r['episodes']} | {r['no_motor_limited_certificate']} "
            f"({100 * r['no_motor_limited_certificate'] / r['episodes']:.1f} %) |",
            flush=True,
        )
    return 0
