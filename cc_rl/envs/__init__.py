"""Gymnasium environments of cc_rl (see :mod:`cc_rl.envs.tendon_arm_avoid`).

Nothing is imported eagerly: importing :mod:`cc_rl.envs` does not load numba or compile kernels.
"""

__all__ = ["TendonArmAvoidEnv", "TendonArmAvoidResidualEnv", "default_config"]


def __getattr__(name):  # lazy re-export
    if name in __all__:
        from cc_rl.envs import tendon_arm_avoid

        return getattr(tendon_arm_avoid, name)
    raise AttributeError(f"module 'cc_rl.envs' has no attribute {name!r}")
