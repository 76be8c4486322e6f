"""Reference policies of the cc_rl benchmark with the Stable-Baselines3 ``predict`` interface.

Every policy maps an observation (``(obs_dim,)`` or a batch ``(n, obs_dim)``, layout
:func:`cc_rl.envs.layout.obs_layout`, decoded by :func:`cc_rl.envs.layout.decode_observation`) to actions in
``[-1, 1]^3`` = planner tendon speeds (m/s) divided by ``ArmConfig.max_tendon_speed_m_s``. Use them on
the DIRECT env ``cc_rl/TendonArmAvoid-v1`` (on the residual env their output would be a residual on top of the planner).

==========  ==========  ==========================================================================
name        privileged  what it is
==========  ==========  ==========================================================================
paper       no          the paper's whole-body potential field, Table I (``PlannerConfig()``), on
                        the EKF estimate and tracked obstacles in the observation
tip-only    no          the same with repulsion at the tip only (``whole_body=False``)
tuned       no          the same planner with parameters from ``configs/tuned_planner.yaml``, found
                        by :func:`tune_planner` (seeded random search on TRAINING seeds only)
oracle      YES         the paper planner on the TRUE tendon lengths and TRUE obstacle centres,
                        read through the env's privileged accessor; an upper reference, not a
                        deployable controller
mpc         no          a planner with a horizon: sampling MPC (cross-entropy method) over 2 s of
                        tendon speeds on the EKF estimate, the tracked obstacles extrapolated at
                        constant velocity, a margin growing with the EKF covariance (:mod:`cc_rl.mpc`)
mpc-oracle  YES         the same MPC on the TRUE state, TRUE arm and TRUE future obstacle paths
                        (:func:`cc_rl.rollout.privileged_state`); an upper reference
tuned+cbf   no          ``tuned`` with a control-barrier-function safety filter: the applied tendon
                        speed is the nearest to the field's that keeps every tracked sphere's
                        barrier condition on the estimate, with a margin growing with the EKF
                        covariance (:mod:`cc_rl.cbf`); ``paper+cbf`` is the same on ``paper``
zero        no          all-zero action (the arm stays put): a floor for the metrics
==========  ==========  ==========================================================================

``make_policy(name, env=None)`` builds one; unknown names raise ``ValueError`` listing valid names.
An MPC with other settings is ``mpc`` or ``mpc-oracle`` followed by ``:KEY=VALUE`` overrides of
:class:`cc_rl.mpc.MPCConfig` (``mpc:horizon_steps=8:blocks=4``: a 0.2 s horizon); a filter with other settings is ``tuned+cbf``
followed by ``:KEY=VALUE`` overrides of :class:`cc_rl.cbf.CBFConfig` (``tuned+cbf:barrier_rate_1_s=8``).
The MPCs keep a warm start per batch row: give ``predict`` SB3's ``episode_start`` flags (as
:func:`cc_rl.rollout.run_episodes` does).
``python -m cc_rl.policies tune ...`` reruns the search and rewrites the YAML.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
from pathlib import Path
from typing import Any, Callable, Dict, List, Mapping, Optional, Protocol, Sequence, Tuple, Union, runtime_checkable

import numpy as np

from cc_rl import ENV_ID, rollout
from cc_rl._nb.planner import compiled_normalized_action
from cc_rl.config import (  # noqa: F401 (load_tuned_planner re-exported)
    PRIVILEGED_POLICIES,
    ArmConfig,
    PlannerConfig,
    base_planner_config,
    load_tuned_planner,
    policy_kind,
    tuned_planner_path,
)
from cc_rl.rollout import as_batch, env_info, observation_size, run_episodes

# The seed ranges' home is cc_rl.seeds; re-exported here, where the policies' tests read them.
from cc_rl.seeds import EVAL_SEED_BASE, TRAIN_SEED_LIMIT, VALID_SEED_BASE, check_train_seed, eval_seeds, tuning_seeds, validation_seeds  # noqa: F401

#: The tuned planner's parameters.
TUNED_PLANNER_PATH = tuned_planner_path()


# --------------------------------------------------------------------------------------------------
# Policies on the observation (and the oracle on the hidden truth)


@runtime_checkable
class BaselinePolicy(Protocol):
    """What every policy :func:`make_policy` builds offers: SB3's ``predict`` on one observation
    ``(obs_dim,)`` or a batch ``(n, obs_dim)`` (unwrapped by :func:`cc_rl.rollout.as_batch`), float32
    actions in [-1, 1]^3 of the same batch shape; its ``name``; whether it is ``privileged`` (reads the
    hidden truth of the envs it controls, through :func:`cc_rl.rollout.privileged_state`); ``obs_dim``."""

    name: str
    privileged: bool
    obs_dim: int

    def predict(
        self, observation: np.ndarray, state: Any = None, episode_start: Any = None, deterministic: bool = True
    ) -> Tuple[np.ndarray, None]: ...


class PlannerPolicy:
    """The potential-field planner on the EKF estimate in the observation (not privileged).

    ``planner``/``arm``: the planner's parameters and the arm model it assumes; ``max_obstacles`` and
    ``residual`` describe the observation layout of the env it reads (on the residual env its output
    is still the planner's action, e.g. to compare with ``info["base_action"]``).
    """

    privileged = False

    def __init__(
        self, planner: PlannerConfig, arm: ArmConfig = ArmConfig(), max_obstacles: int = 1, residual: bool = False, name: str = "planner"
    ) -> None:
        self.planner = planner
        self.arm = arm
        self.name = name
        self.residual = residual
        self.obs_dim = observation_size(max_obstacles, residual)
        self.max_obstacles = max_obstacles

    def _parse(self, o: np.ndarray) -> Tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        from cc_rl.envs.layout import decode_observation

        d = decode_observation(o, self.arm, self.max_obstacles, self.residual)
        return d["q_hat"], d["goal"], d["obstacle_pos"], d["obstacle_present"]

    def _act(self, q: np.ndarray, goal: np.ndarray, obs_pos: np.ndarray, present: np.ndarray) -> np.ndarray:
        # compiled: planner.normalized_action's float32 actions, the field itself ~1,000x faster (decoding stays in Python)
        return compiled_normalized_action(q, goal, obs_pos, present, self.planner, self.arm)

    def predict(
        self, observation: np.ndarray, state: Any = None, episode_start: Any = None, deterministic: bool = True
    ) -> Tuple[np.ndarray, None]:
        """Actions in [-1, 1]^3 for one observation or a batch; SB3 signature (state is ignored)."""
        o, single = as_batch(observation, self.obs_dim)
        a = self._act(*self._parse(o))
        return (a[0] if single else a), None


class OraclePolicy(PlannerPolicy):
    """PRIVILEGED: the planner on the TRUE tendon lengths and TRUE obstacle centres.

    Constructed with the env(s) it controls (a single env or a list, one per batch row, any wrapper
    depth); reads the hidden truth through :func:`cc_rl.rollout.privileged_state` each step. Goal and obstacle presence come from
    the observation. Uses the nominal arm model (under model mismatch only the state is exact).
    """

    privileged = True

    def __init__(
        self,
        envs: Union[Any, Sequence[Any]],
        planner: PlannerConfig = PlannerConfig(),
        arm: ArmConfig = ArmConfig(),
        max_obstacles: int = 1,
        residual: bool = False,
        name: str = "oracle",
    ) -> None:
        super().__init__(planner, arm, max_obstacles, residual, name)
        self.envs = list(envs) if isinstance(envs, (list, tuple)) else [envs]
        for e in self.envs:
            rollout.check_privileged_env(e, f"policy {name!r}")  # fails early with a clear message

    def predict(
        self, observation: np.ndarray, state: Any = None, episode_start: Any = None, deterministic: bool = True
    ) -> Tuple[np.ndarray, None]:
        o, single = as_batch(observation, self.obs_dim)
        if len(o) > len(self.envs):
            raise ValueError(f"oracle got {len(o)} observations but controls {len(self.envs)} env(s)")
        _, goal, obs_pos, present = self._parse(o)
        q = np.empty((len(o), 3))
        pos = obs_pos.copy()
        for i in range(len(o)):
            st = rollout.privileged_state(self.envs[i])
            q[i] = st["q_true"]
            pos[i] = np.asarray(st["obstacle_pos"], dtype=np.float64).reshape(self.max_obstacles, 3)
        a = self._act(q, goal, pos, present)
        return (a[0] if single else a), None


class ZeroPolicy:
    """All-zero action: the arm does not move."""

    privileged = False
    name = "zero"

    def __init__(self, obs_dim: int) -> None:
        self.obs_dim = obs_dim

    def predict(
        self, observation: np.ndarray, state: Any = None, episode_start: Any = None, deterministic: bool = True
    ) -> Tuple[np.ndarray, None]:
        o, single = as_batch(observation, self.obs_dim)
        a = np.zeros((len(o), 3), dtype=np.float32)
        return (a[0] if single else a), None


# --------------------------------------------------------------------------------------------------
# Tuned planner parameters


BASELINES: Tuple[str, ...] = ("paper", "tip-only", "tuned", "tuned+cbf", "paper+cbf", "oracle", "mpc", "mpc-oracle", "zero")
#: Baselines evaluated by default (``zero`` is only a floor, ``paper+cbf`` a variant: both on request).
DEFAULT_BASELINES: Tuple[str, ...] = ("paper", "tip-only", "tuned", "tuned+cbf", "oracle", "mpc", "mpc-oracle")


@dataclasses.dataclass(frozen=True)
class PolicyName:
    """A baseline policy's name, read: ``kind`` (:func:`cc_rl.config.policy_kind`), ``base`` (the field
    planner of a field or a filter, ``mpc`` or ``mpc-oracle`` for an MPC, else the name), ``config``
    (the :class:`cc_rl.mpc.MPCConfig` or :class:`cc_rl.cbf.CBFConfig` with the name's overrides; None
    for the others) and ``label``, the name as given."""

    label: str
    kind: str
    base: str
    config: Any = None

    @property
    def privileged(self) -> bool:
        """Whether the policy reads the hidden truth of the env it controls."""
        return self.base in PRIVILEGED_POLICIES


def parse_policy_name(name: str) -> PolicyName:
    """The one reading of a baseline's name, wherever one is given (``evaluate.py --policy``, a DAgger
    teacher, a residual env's ``base_planner``): one of :data:`BASELINES`, or an MPC or a filter with
    ``:KEY=VALUE`` overrides. ValueError naming the problem (an unknown name, a bad override)."""
    kind = policy_kind(name)
    if kind == "mpc":
        from cc_rl.mpc import config_from_name

        return PolicyName(name, kind, *config_from_name(name))
    if kind == "filter":
        from cc_rl.cbf import config_from_name as filter_config_from_name

        return PolicyName(name, kind, *filter_config_from_name(name))
    if kind is None:
        raise ValueError(f"unknown policy {name!r}; valid names: {list(BASELINES)} (also mpc:KEY=VALUE... and tuned+cbf:KEY=VALUE...)")
    return PolicyName(name, kind, name)


def is_baseline(name: str) -> bool:
    """Whether ``name`` names a policy :func:`make_policy` builds: one of :data:`BASELINES` or an MPC or
    safety filter with other settings (a malformed ``mpc:...`` or ``...+cbf:...`` raises its ValueError)."""
    if policy_kind(name) is None:
        return False
    parse_policy_name(name)
    return True


def _field_policy(p: PolicyName, arm: ArmConfig, k: int, residual: bool, envs: Sequence[Any], obs_dim: int) -> Any:
    return PlannerPolicy(base_planner_config(p.base), arm, k, residual, p.label)


def _filter_policy(p: PolicyName, arm: ArmConfig, k: int, residual: bool, envs: Sequence[Any], obs_dim: int) -> Any:
    from cc_rl.cbf import CBFPolicy

    return CBFPolicy(p.base, p.config, arm, k, residual, name=p.label)


def _mpc_policy(p: PolicyName, arm: ArmConfig, k: int, residual: bool, envs: Sequence[Any], obs_dim: int) -> Any:
    from cc_rl.mpc import MPCPolicy

    return MPCPolicy(p.config, arm, k, residual, privileged=p.privileged, envs=list(envs) if p.privileged else None, name=p.label)


def _oracle_policy(p: PolicyName, arm: ArmConfig, k: int, residual: bool, envs: Sequence[Any], obs_dim: int) -> Any:
    return OraclePolicy(list(envs), PlannerConfig(), arm, k, residual, p.label)


def _zero_policy(p: PolicyName, arm: ArmConfig, k: int, residual: bool, envs: Sequence[Any], obs_dim: int) -> Any:
    return ZeroPolicy(obs_dim)


#: The factory of each kind of policy name.
POLICY_FACTORIES: Dict[str, Callable[..., Any]] = {
    "field": _field_policy,
    "filter": _filter_policy,
    "mpc": _mpc_policy,
    "oracle": _oracle_policy,
    "zero": _zero_policy,
}


def build_policy(
    p: PolicyName, arm: ArmConfig, max_obstacles: int, residual: bool = False, envs: Sequence[Any] = (), obs_dim: Optional[int] = None
) -> Any:
    """The policy ``p`` (a :class:`BaselinePolicy`) for observations with ``max_obstacles`` slots (``residual``: the residual
    layout; ``obs_dim`` their size, by default the layout's) acting on the arm model ``arm``; a
    privileged policy reads the truth of ``envs``, the batch it controls row by row."""
    if p.privileged and not envs:
        raise ValueError(f"policy {p.base!r} is privileged and needs the env it controls: make_policy({p.base!r}, env)")
    dim = observation_size(max_obstacles, residual) if obs_dim is None else obs_dim
    return POLICY_FACTORIES[p.kind](p, arm, max_obstacles, residual, envs, dim)


def make_policy(name: str, env: Any = None, envs: Optional[Sequence[Any]] = None) -> Any:
    """Build baseline ``name`` (a :class:`BaselinePolicy`) for ``env`` (its observation layout and arm);
    ``oracle`` needs ``env``.

    ``envs`` (optional): the batch of envs an oracle controls row by row (defaults to ``[env]``).
    Without an env the defaults (ArmConfig(), 3 PSPs, 1 obstacle slot) are assumed.
    """
    p = parse_policy_name(name)
    if env is None:
        return build_policy(p, ArmConfig(), 1, False, list(envs or ()))
    info = env_info(env)
    return build_policy(p, info.arm, info.max_obstacles, info.residual, list(envs) if envs else [env], info.obs_dim)


# --------------------------------------------------------------------------------------------------
# Tuning: seeded random search on training seeds


#: Search space of :func:`tune_planner` (log-uniform for eta, uniform otherwise; n_psp integer).
SEARCH_SPACE: Dict[str, Tuple[float, float]] = {
    "repulsion_gain": (1e-9, 1e-5),  # eta, m^3/s (log-uniform)
    "influence_distance_m": (0.02, 0.12),  # rho0
    "attraction_gain_1_s": (0.5, 5.0),  # c
    "n_psp": (1, 6),
}


def sample_candidates(n: int, seed: int) -> List[PlannerConfig]:
    """``n`` planner configs: Table I first, then ``n - 1`` seeded random draws from SEARCH_SPACE."""
    rng = np.random.default_rng(seed)
    out = [PlannerConfig()]
    for _ in range(max(0, n - 1)):
        lo, hi = SEARCH_SPACE["repulsion_gain"]
        eta = float(10 ** rng.uniform(math.log10(lo), math.log10(hi)))
        rho0 = float(rng.uniform(*SEARCH_SPACE["influence_distance_m"]))
        c = float(rng.uniform(*SEARCH_SPACE["attraction_gain_1_s"]))
        n_psp = int(rng.integers(int(SEARCH_SPACE["n_psp"][0]), int(SEARCH_SPACE["n_psp"][1]) + 1))
        out.append(PlannerConfig(attraction_gain_1_s=c, repulsion_gain=eta, influence_distance_m=rho0, n_psp=n_psp))
    return out


def tune_planner(
    scenarios: Sequence[str], n_candidates: int = 24, episodes: int = 16, seed: int = 0, n_envs: int = 8, verbose: bool = True
) -> Dict[str, Any]:
    """Seeded random search of planner parameters on TRAINING seeds (reset seeds 100_000 seed + i).

    Score of a candidate = mean over ``scenarios`` of (success rate - collision rate) over
    ``episodes`` episodes each on the direct env; ties broken by mean min clearance. Returns a dict
    with the best parameters, its score and the full leaderboard (for the YAML).
    """
    import gymnasium as gym

    seeds = tuning_seeds(seed, episodes)
    cands = sample_candidates(n_candidates, seed)
    envs = {sc: [gym.make(ENV_ID, scenario=sc) for _ in range(min(n_envs, episodes))] for sc in scenarios}
    board: List[Dict[str, Any]] = []
    t0 = time.time()
    for ci, cand in enumerate(cands):
        per = {}
        for sc in scenarios:
            info = env_info(envs[sc][0])
            pol = PlannerPolicy(cand, info.arm, info.max_obstacles, info.residual, "candidate")
            recs = run_episodes(envs[sc], pol, seeds)
            per[sc] = {
                "success_rate": float(np.mean([r["success"] for r in recs])),
                "collision_rate": float(np.mean([r["collided"] for r in recs])),
                "mean_min_clearance_m": float(np.mean([r["min_clearance_m"] for r in recs])),
            }
        score = float(np.mean([v["success_rate"] - v["collision_rate"] for v in per.values()]))
        clear = float(np.mean([v["mean_min_clearance_m"] for v in per.values()]))
        board.append({"index": ci, "score": score, "mean_min_clearance_m": clear, "planner": dataclasses.asdict(cand), "per_scenario": per})
        if verbose:
            print(
                f"[tune] {ci + 1}/{len(cands)} score={score:+.3f} clearance={clear * 1000:.1f}mm {dataclasses.asdict(cand)} "
                f"({time.time() - t0:.0f}s)",
                flush=True,
            )
    for es in envs.values():
        for e in es:
            e.close()
    best = max(board, key=lambda b: (b["score"], b["mean_min_clearance_m"], -b["index"]))
    return {"planner": best["planner"], "score": best["score"], "leaderboard": sorted(board, key=lambda b: -b["score"])}


def write_yaml_atomic(path: Union[str, Path], data: Mapping[str, Any], header: str = "") -> None:
    """Write ``data`` as YAML to ``path``, whole or not at all (:func:`cc_rl.cli.write_atomic`)."""
    import yaml

    from cc_rl.cli import write_text_atomic

    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    text = header + yaml.safe_dump(json.loads(json.dumps(data)), sort_keys=False)
    write_text_atomic(p, text)


def _main(argv: Optional[Sequence[str]] = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m cc_rl.policies", description="Reference policies: tune the planner.")
    sub = ap.add_subparsers(dest="cmd", required=True)
    t = sub.add_parser("tune", help="seeded random search of planner parameters on training seeds")
    t.add_argument("--scenario", default="all", help="scenario name, comma list or 'all'")
    t.add_argument("--candidates", type=int, default=24, help="planner parameter sets tried (Table I first)")
    t.add_argument("--episodes", type=int, default=16, help="training episodes per scenario and candidate")
    t.add_argument("--seed", type=int, default=0, help="seed of the draws and of the training episodes")
    t.add_argument("--n-envs", type=int, default=8, help="envs stepped in lockstep")
    t.add_argument(
        "--out",
        default="runs/tuned_planner.yaml",
        help="the YAML written; the 'tuned' baseline reads configs/tuned_planner.yaml: pass that path to replace it",
    )
    t.formatter_class = argparse.ArgumentDefaultsHelpFormatter
    args = ap.parse_args(argv)
    try:
        from cc_rl.scenarios import SCENARIOS

        names = list(SCENARIOS) if args.scenario == "all" else [s for s in args.scenario.split(",") if s]
        bad = [s for s in names if s not in SCENARIOS]
        if bad:
            raise ValueError(f"unknown scenario(s) {bad}; valid: {list(SCENARIOS)}")
        if args.candidates < 1 or args.episodes < 1:
            raise ValueError("--candidates and --episodes must be >= 1")
        res = tune_planner(names, args.candidates, args.episodes, args.seed, args.n_envs)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    cmd = "python -m cc_rl.policies " + " ".join(sys.argv[1:] if argv is None else argv)
    data = {
        "planner": res["planner"],
        "found_by": {
            "command": cmd.strip(),
            "method": "seeded random search (Table I + candidates-1 draws), direct env, training seeds only",
            "search_space": {k: list(v) for k, v in SEARCH_SPACE.items()},
            "scenarios": names,
            "episodes_per_scenario": args.episodes,
            "train_reset_seeds": f"100000*({args.seed} % 10) + [0, {args.episodes})",
            "score": "mean over scenarios of success_rate - collision_rate; ties by mean min clearance",
            "best_score": res["score"],
        },
        "leaderboard_top5": res["leaderboard"][:5],
    }
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    write_yaml_atomic(args.out, data, header="# Tuned potential-field planner (the 'tuned' baseline). Generated; do not edit by hand.\n")
    print(f"wrote {args.out}: {res['planner']} score={res['score']:+.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(_main())
