"""Threads and memory for the batched step: the shared thread pool, huge-page buffers, the prefetch
hint. No results depend on anything here (the step is bit-identical whatever the split)."""

from __future__ import annotations

import itertools
import mmap
import os
import threading
from concurrent.futures import ThreadPoolExecutor
from typing import Any, Callable, Optional, Sequence

import numpy as np
from llvmlite import ir
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic

__all__ = ["AUTO_PARALLEL_MIN_ENVS", "available_cores", "zeros_huge_pages", "run_tasks", "prefetch"]


@intrinsic
def prefetch(typingctx, addr):
    """LLVM's prefetch (read, keep in all cache levels) of the byte at address ``addr``."""

    def codegen(context, builder, signature, args):
        i8p, i32 = ir.IntType(8).as_pointer(), ir.IntType(32)
        fn = cgutils.get_or_insert_function(builder.module, ir.FunctionType(ir.VoidType(), [i8p, i32, i32, i32]), "llvm.prefetch.p0")
        builder.call(fn, [builder.inttoptr(args[0], i8p), ir.Constant(i32, 0), ir.Constant(i32, 3), ir.Constant(i32, 1)])
        return context.get_dummy_value()

    return types.void(types.intp), codegen


#: ``parallel=None`` uses threads from this many arms on (below it a step is too short to split).
AUTO_PARALLEL_MIN_ENVS = 1024


def available_cores() -> int:
    """CPU cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def zeros_huge_pages(shape: tuple) -> np.ndarray:
    """float64 zeros, backed where the OS allows by transparent huge pages: the episode buffer is
    ~100 KB per arm and each step reads one row per arm, so 4 KB pages cost a TLB miss per arm per
    step and a page fault per 4 KB on first use (~1 ms per arm on a VM)."""
    n = int(np.prod(shape))
    if n * 8 < (4 << 20) or not hasattr(mmap, "MADV_HUGEPAGE"):
        return np.zeros(shape)
    buf = mmap.mmap(-1, n * 8, flags=mmap.MAP_PRIVATE | mmap.MAP_ANONYMOUS)  # zero-filled
    try:
        buf.madvise(mmap.MADV_HUGEPAGE)
    except OSError:  # THP disabled: ordinary pages
        pass
    return np.frombuffer(buf, dtype=np.float64, count=n).reshape(shape)


_POOL: Optional[ThreadPoolExecutor] = None
_POOL_LOCK = threading.Lock()


def _forget_pool_in_child() -> None:
    """A forked child inherits the pool object but not its threads: start afresh (else it hangs)."""
    global _POOL, _POOL_LOCK
    _POOL, _POOL_LOCK = None, threading.Lock()


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_forget_pool_in_child)


def _thread_pool() -> ThreadPoolExecutor:
    """One process-wide pool for the parallel step and resets (created on first use)."""
    global _POOL
    with _POOL_LOCK:
        if _POOL is None:
            _POOL = ThreadPoolExecutor(max_workers=max(1, available_cores() - 1), thread_name_prefix="cc_rl")
        return _POOL


def run_tasks(tasks: Sequence[Callable[[], Any]], n_threads: int) -> None:
    """Run ``tasks`` on ``n_threads`` threads (the caller's and the shared pool's), each thread taking
    the next task as it frees up; compiled work releases the GIL, so they run in parallel. Re-raises
    the first exception of a task."""
    ticket = itertools.count()  # next() is atomic under the GIL: a shared work queue
    n_tasks = len(tasks)

    def work() -> None:
        for j in iter(ticket.__next__, None):
            if j >= n_tasks:
                return
            tasks[j]()

    futs = [_thread_pool().submit(work) for _ in range(min(n_threads, n_tasks) - 1)]
    try:
        work()
    finally:
        for f in futs:
            f.result()
