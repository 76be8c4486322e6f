"""The one place for cc_rl's numba options and its on-disk cache.

Every compiled function of cc_rl is decorated with one of these (importing this module installs the
cache locator, :func:`cc_rl._numba_cache.install`, before any kernel is compiled):

``@jit_kernel``       cached, no fast-math (the floats of the numpy references, operation for
                      operation), numpy's error model (a division by zero gives inf or nan, as numpy
                      does, instead of raising), the GIL released (threads step arms in parallel)
``@jit_kernel_py``    the same with Python's error model: a division by zero raises (the sampler and
                      the generator, whose code must never divide by zero)
``@jit_borrowing``    :data:`jit_kernel` without numba's reference counting (NRT): for kernels
                      that only read and write buffers their caller owns and call per point or per
                      segment. numba counts a reference per array argument at every call (an atomic
                      increment and decrement); without NRT those cost nothing. Such a kernel must
                      not allocate (numba refuses to compile it) and must not return an array.
``@jit_borrowing_py`` the same with Python's error model (:data:`jit_kernel_py`'s)
``jit(**options)``    either, with numba options added or changed (the allocator's ``inline``)
"""

from __future__ import annotations

from typing import Any, Callable

from numba import njit

from cc_rl import _numba_cache

_numba_cache.install()

#: The options of :data:`jit_kernel`. The error model and reference counting (``_nrt``) are set
#: explicitly: numba lets a kernel compiled first from inside another inherit the caller's unset
#: options, so a helper's semantics would otherwise depend on which caller compiled it first.
KERNEL_OPTIONS: dict[str, Any] = dict(cache=True, fastmath=False, error_model="numpy", nogil=True, _nrt=True)
#: The options of :data:`jit_kernel_py` (Python's error model).
KERNEL_PY_OPTIONS: dict[str, Any] = dict(cache=True, fastmath=False, error_model="python", nogil=True, _nrt=True)


def jit(python_errors: bool = False, **options: Any) -> Callable[[Callable[..., Any]], Any]:
    """numba's ``njit`` with cc_rl's options (:data:`KERNEL_PY_OPTIONS` if ``python_errors``, else
    :data:`KERNEL_OPTIONS`), updated by ``options``."""
    return njit(**{**(KERNEL_PY_OPTIONS if python_errors else KERNEL_OPTIONS), **options})


jit_kernel = jit()
jit_kernel_py = jit(python_errors=True)
#: numba's ``_nrt`` option is internal (its own tests use it); numba is pinned in constraints.txt, and
#: tests/test_numba_cache.py holds these kernels free of reference counting.
jit_borrowing = jit(_nrt=False)
jit_borrowing_py = jit(python_errors=True, _nrt=False)
