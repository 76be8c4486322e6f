"""The reference policies of the cc_rl benchmark with the Stable-Baselines3 ``predict`` interface.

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
                        constant velocity, a margin growing with the EKF covariance (:mod:`cc_rl.policies.mpc`)
mpc-oracle  YES         the same MPC on the TRUE state, TRUE arm and TRUE future obstacle paths
                        (:func:`cc_rl.rollout.privileged_state`); an upper reference
tuned+cbf   no          ``tuned`` with a control-barrier-function safety filter: the applied tendon
                        speed is the nearest to the field's that keeps every tracked sphere's
                        barrier condition on the estimate, with a margin growing with the EKF
                        covariance (:mod:`cc_rl.policies.cbf`); ``paper+cbf`` is the same on ``paper``
zero        no          all-zero action (the arm stays put): a floor for the metrics
==========  ==========  ==========================================================================

``make_policy(name, env=None)`` builds one; unknown names raise ``ValueError`` listing valid names.
An MPC with other settings is ``mpc`` or ``mpc-oracle`` followed by ``:KEY=VALUE`` overrides of
:class:`cc_rl.policies.mpc.MPCConfig` (``mpc:horizon_steps=8:blocks=4``: a 0.2 s horizon); a filter with other settings is ``tuned+cbf``
followed by ``:KEY=VALUE`` overrides of :class:`cc_rl.policies.cbf.CBFConfig` (``tuned+cbf:barrier_rate_1_s=8``).
The MPCs keep a warm start per batch row: give ``predict`` SB3's ``episode_start`` flags (as
:func:`cc_rl.rollout.run_episodes` does).
``python -m cc_rl.policies tune ...`` reruns the search and rewrites the YAML.

Its modules: :mod:`~cc_rl.policies.base` (the :class:`BaselinePolicy` Protocol),
:mod:`~cc_rl.policies.field` (the field planners, the oracle, zero), :mod:`~cc_rl.policies.mpc`,
:mod:`~cc_rl.policies.cbf` (the safety filter), :mod:`~cc_rl.policies.registry` (names to policies),
:mod:`~cc_rl.policies.tuner` (the ``tuned`` parameters' search) and :mod:`~cc_rl.policies.inference`
(a saved SB3 network's fixed-order float64 action). This module is their public face.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, Dict

#: The public names and the module of each. Imported at first use, so that importing one module of the
#: package (the MPC's kernels, say) neither loads the others nor puts them in the compiled code's cache
#: stamp (cc_rl/_numba_cache.py).
_HOMES: Dict[str, str] = {
    "BaselinePolicy": "base",
    "BatchPolicy": "base",
    "PlannerPolicy": "field",
    "OraclePolicy": "field",
    "ZeroPolicy": "field",
    "BASELINES": "registry",
    "DEFAULT_BASELINES": "registry",
    "POLICY_FACTORIES": "registry",
    "PolicyName": "registry",
    "parse_policy_name": "registry",
    "is_baseline": "registry",
    "build_policy": "registry",
    "make_policy": "registry",
    "SEARCH_SPACE": "tuner",
    "sample_candidates": "tuner",
    "tune_planner": "tuner",
    "write_yaml_atomic": "tuner",
    "TUNED_PLANNER_PATH": "tuner",
}

#: Names the 2.3 module re-exported from their homes, kept for one more release (a DeprecationWarning).
_FORWARDED: Dict[str, str] = {
    "load_tuned_planner": "cc_rl.config",
    "EVAL_SEED_BASE": "cc_rl.seeds",
    "TRAIN_SEED_LIMIT": "cc_rl.seeds",
    "VALID_SEED_BASE": "cc_rl.seeds",
    "check_train_seed": "cc_rl.seeds",
    "eval_seeds": "cc_rl.seeds",
    "tuning_seeds": "cc_rl.seeds",
    "validation_seeds": "cc_rl.seeds",
}

# a literal list (documentation tools read it without running the module); tests hold it to _HOMES
__all__ = [
    "BaselinePolicy",
    "BatchPolicy",
    "PlannerPolicy",
    "OraclePolicy",
    "ZeroPolicy",
    "BASELINES",
    "DEFAULT_BASELINES",
    "POLICY_FACTORIES",
    "PolicyName",
    "parse_policy_name",
    "is_baseline",
    "build_policy",
    "make_policy",
    "SEARCH_SPACE",
    "sample_candidates",
    "tune_planner",
    "write_yaml_atomic",
    "TUNED_PLANNER_PATH",
]

if TYPE_CHECKING:  # the names for type checkers (ruff cannot read __all__ from _HOMES)
    from cc_rl.policies.base import BaselinePolicy, BatchPolicy  # noqa: F401
    from cc_rl.policies.field import OraclePolicy, PlannerPolicy, ZeroPolicy  # noqa: F401
    from cc_rl.policies.registry import (  # noqa: F401
        BASELINES,
        DEFAULT_BASELINES,
        POLICY_FACTORIES,
        PolicyName,
        build_policy,
        is_baseline,
        make_policy,
        parse_policy_name,
    )
    from cc_rl.policies.tuner import SEARCH_SPACE, TUNED_PLANNER_PATH, sample_candidates, tune_planner, write_yaml_atomic  # noqa: F401


def __getattr__(name: str) -> Any:
    import importlib

    home = _HOMES.get(name)
    if home is not None:
        return getattr(importlib.import_module(f"cc_rl.policies.{home}"), name)
    if name in _FORWARDED:
        import warnings

        warnings.warn(
            f"cc_rl.policies.{name} is {_FORWARDED[name]}.{name}; the old name goes in cc_rl 3.0", DeprecationWarning, stacklevel=2
        )
        return getattr(importlib.import_module(_FORWARDED[name]), name)
    raise AttributeError(f"module 'cc_rl.policies' has no attribute {name!r}")


def __dir__() -> list:
    return sorted(set(globals()) | set(_HOMES))
