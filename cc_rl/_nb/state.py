"""The one state object across the compiled step's boundary: :class:`ArmBatchState`, the N arms' packed
buffers as one numba structref.

:class:`cc_rl.envs.batch_sim.BatchSim` owns the arrays and builds the state once
(:func:`arm_batch_state`); the kernels of :mod:`cc_rl.envs.core` that Python calls (load, sample and
load, step) take it instead of a dozen arrays, and read its fields once at their top. A structref is a
pointer to the arrays, not a copy: the kernels write the sim's own buffers. It also costs less to pass
than the arrays one by one (about 0.2 us per call less, measured).

Its fields, in :data:`FIELDS` (name, numba type, what it holds; N arms, T steps, K obstacle slots):
"""

from __future__ import annotations

from types import SimpleNamespace
from typing import Any, Tuple

import numpy as np
from numba import config, types
from numba.experimental import structref

from cc_rl._nb.jit import jit_kernel

#: The buffers, declared once: (field, numba type, contents). Every array is C-contiguous.
FIELDS: Tuple[Tuple[str, Any, str], ...] = (
    ("prm", types.float64[::1], "(P,) arm, EKF, planner and task parameters: layout PARAMS"),
    ("psp_xi", types.float64[::1], "(n_psp,) the planner's PSPs as arc fractions"),
    ("ep", types.float64[:, :, ::1], "(N, T+1, ROW) the episode rows: layout EPISODE_ROW"),
    ("es", types.float64[:, ::1], "(N, 5 + 2K) the episode statics: layout EPISODE"),
    ("st", types.float64[:, ::1], "(N, S) the arm state (true q, estimate, covariance, ...): layout STATE"),
    ("t", types.int64[::1], "(N,) step counts"),
    ("obs", types.float32[:, ::1], "(N, obs_dim) observations"),
    ("lo", types.float64[::1], "(obs_dim,) the observation's lower bounds"),
    ("hi", types.float64[::1], "(obs_dim,) its upper bounds"),
    ("reward", types.float64[::1], "(N,) rewards"),
    ("flags", types.bool_[:, ::1], "(N, 2) terminated, truncated"),
    ("info", types.float64[:, ::1], "(N, M) per-step info: layout INFO"),
)
if __doc__:  # (python -OO strips docstrings)
    __doc__ += "\n".join(f"* ``{name}`` {what}" for name, _, what in FIELDS) + "\n"


@structref.register
class ArmBatchStateType(types.StructRef):
    """numba's type of :class:`ArmBatchState`."""

    def preprocess_fields(self, fields: Any) -> Any:
        return tuple((name, types.unliteral(typ)) for name, typ in fields)


class ArmBatchState(structref.StructRefProxy):
    """The Python handle of the state (opaque: Python reads the arrays through the sim that owns them)."""


structref.define_boxing(ArmBatchStateType, ArmBatchState)

#: The one concrete type (the fields above).
ARM_BATCH_STATE = ArmBatchStateType([(name, typ) for name, typ, _ in FIELDS])


@jit_kernel
def _new_state(prm, psp_xi, ep, es, st, t, obs, lo, hi, reward, flags, info):  # pragma: no cover - compiled
    s = structref.new(ARM_BATCH_STATE)  # type: ignore[call-arg, var-annotated]  # numba intrinsic: typed in jit code
    s.prm, s.psp_xi, s.ep, s.es, s.st, s.t = prm, psp_xi, ep, es, st, t
    s.obs, s.lo, s.hi, s.reward, s.flags, s.info = obs, lo, hi, reward, flags, info
    return s


def arm_batch_state(*arrays: np.ndarray) -> ArmBatchState:
    """The state over ``arrays``, given in :data:`FIELDS`' order (ValueError naming the first that is not
    of its field's dtype, dimension or C layout: the kernels would write a copy, not the sim's buffer)."""
    if len(arrays) != len(FIELDS):
        names = ", ".join(n for n, _, _ in FIELDS)
        raise ValueError(f"an ArmBatchState takes {len(FIELDS)} arrays ({names}), got {len(arrays)}")
    for a, (name, typ, _) in zip(arrays, FIELDS):
        ok = isinstance(a, np.ndarray) and a.dtype == np.dtype(str(typ.dtype)) and a.ndim == typ.ndim
        if not (ok and a.flags.c_contiguous and a.flags.writeable):
            got = f"{getattr(a, 'dtype', type(a).__name__)} of shape {np.shape(a)}"
            if isinstance(a, np.ndarray):
                got += f" (C-contiguous {a.flags.c_contiguous}, writable {a.flags.writeable})"
            raise ValueError(f"ArmBatchState field {name!r} must be a writable C-contiguous {typ}, got {got}")
    if getattr(config, "DISABLE_JIT", False):  # NUMBA_DISABLE_JIT=1: the kernels run as Python and read the same attributes
        return SimpleNamespace(**{name: a for a, (name, _, _) in zip(arrays, FIELDS)})  # type: ignore[return-value]
    return _new_state(*arrays)
