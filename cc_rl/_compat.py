"""Old attribute paths kept working after a name moved to its one home in another module."""

from __future__ import annotations

import sys
import types
from typing import Mapping, Tuple


def _view(home: types.ModuleType, name: str) -> property:
    return property(lambda self: getattr(home, name), lambda self, value: setattr(home, name, value),
                    doc=f"{home.__name__}.{name}")


def forward(module_name: str, names: Mapping[str, Tuple[types.ModuleType, str]]) -> None:
    """Make module ``module_name``'s attributes ``names`` (name -> (home module, name there)) views of
    their homes: reading AND setting them (e.g. a test's ``monkeypatch.setattr``) reach the one home,
    so code reading the home sees the change. (Properties of the module's class: data descriptors.)"""
    mod = sys.modules[module_name]
    for name in names:
        mod.__dict__.pop(name, None)
    views = {name: _view(home, attr) for name, (home, attr) in names.items()}
    mod.__class__ = type("ForwardingModule", (type(mod),), views)
