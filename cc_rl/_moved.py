"""The import paths of modules that moved into the layered packages in 2.4, kept working.

``import cc_rl.mpc``, ``python -m cc_rl.learnability ...`` and a model zip that pickled
``cc_rl.lagrangian.DualAscent`` still work: the old name is bound to the SAME module object as the new
one (``cc_rl.mpc is cc_rl.policies.mpc``), so there is one copy of every class and of every module's
state. Importing an old name from code warns (DeprecationWarning, which Python shows for code run as
``__main__`` and in tests); running one with ``-m`` does not, so that a command recorded in a published
result runs as written, quietly (what the tools record from now on names the new modules). The old
names go in 3.0.
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.machinery
import importlib.util
import sys
import warnings
from types import CodeType, ModuleType
from typing import Dict, Optional, Sequence

_REFERENCE = ("kinematics", "estimation", "planner", "obstacles")
_POLICIES = ("mpc", "cbf", "inference")
_EXPERIMENTS = (
    "ablation", "bench", "checkpoints", "curves", "dagger", "distill_limits", "evaluate", "front", "her", "history",
    "lagrangian", "learnability", "reproduce", "run", "sb3", "sb3_vec_env", "stats", "sweep", "train",
)  # fmt: skip

#: ``{old top-level name: its package now}``: ``cc_rl.<old>`` is ``cc_rl.<package>.<old>``.
MOVED: Dict[str, str] = {
    **{m: "cc_rl.reference" for m in _REFERENCE},
    **{m: "cc_rl.policies" for m in _POLICIES},
    **{m: "cc_rl.experiments" for m in _EXPERIMENTS},
}


def new_name(old: str) -> Optional[str]:
    """The module's name now for an old one (``cc_rl.sweep.spec`` -> ``cc_rl.experiments.sweep.spec``), or None."""
    parts = old.split(".")
    if len(parts) < 2 or parts[0] != "cc_rl" or parts[1] not in MOVED:
        return None
    return ".".join([MOVED[parts[1]], *parts[1:]])


class _Alias(importlib.abc.Loader):
    """Loads an old name as the new module itself; gives runpy the new module's code for ``-m``."""

    def __init__(self, target: str) -> None:
        self.target = target
        self.real_spec: Optional[importlib.machinery.ModuleSpec] = None

    def create_module(self, spec: importlib.machinery.ModuleSpec) -> ModuleType:
        if not _running_as_main(spec.name):
            warnings.warn(f"{spec.name} moved to {self.target}; the old name goes in cc_rl 3.0", DeprecationWarning, stacklevel=2)
        module = importlib.import_module(self.target)
        self.real_spec = module.__spec__
        return module

    def exec_module(self, module: ModuleType) -> None:
        # the target module is already executed; importlib has just set its __spec__ to the old name's
        # (it does so unconditionally): put its own back, which runpy and find_spec read
        module.__spec__ = self.real_spec

    def get_code(self, fullname: str) -> Optional[CodeType]:
        spec = importlib.util.find_spec(self.target)
        loader = spec.loader if spec is not None else None
        return loader.get_code(self.target) if isinstance(loader, importlib.abc.InspectLoader) else None

    def is_package(self, fullname: str) -> bool:
        spec = importlib.util.find_spec(self.target)
        return spec is not None and spec.submodule_search_locations is not None


def _running_as_main(name: str) -> bool:
    """Whether ``python -m name`` is locating ``name`` now (Python keeps ``sys.argv[0] == "-m"`` until it has)."""
    argv = getattr(sys, "orig_argv", [])
    return sys.argv[:1] == ["-m"] and any(a == "-m" and b == name for a, b in zip(argv, argv[1:]))


class MovedModuleFinder(importlib.abc.MetaPathFinder):
    """The finder of :data:`MOVED`'s old names (first on ``sys.meta_path``, installed by ``import cc_rl``)."""

    def find_spec(
        self, fullname: str, path: Optional[Sequence[str]] = None, target: Optional[ModuleType] = None
    ) -> Optional[importlib.machinery.ModuleSpec]:
        new = new_name(fullname)
        if new is None:
            return None
        real = importlib.util.find_spec(new)
        if real is None:
            return None
        loader = _Alias(new)
        spec = importlib.util.spec_from_loader(fullname, loader, origin=real.origin, is_package=real.submodule_search_locations is not None)
        return spec


def install() -> None:
    """Put :class:`MovedModuleFinder` first on ``sys.meta_path`` (once)."""
    if not any(isinstance(f, MovedModuleFinder) for f in sys.meta_path):
        sys.meta_path.insert(0, MovedModuleFinder())
