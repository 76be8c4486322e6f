"""Where the bundled YAML lives: ``configs/`` of a source checkout, or its copy inside an installed wheel.

The repository keeps user-facing YAML at the top level (``configs/scenarios``, ``configs/hyperparams``,
``configs/tuned_planner.yaml``); ``pyproject.toml`` ships the same folder as ``cc_rl/_configs`` so that a
plain ``pip install`` (not only an editable one) finds the scenarios.
"""

from __future__ import annotations

from pathlib import Path

_PACKAGE = Path(__file__).resolve().parent


def config_dir() -> Path:
    """The folder holding ``scenarios/``, ``hyperparams/`` and ``tuned_planner.yaml``."""
    checkout = _PACKAGE.parent / "configs"
    if (checkout / "scenarios").is_dir():
        return checkout
    installed = _PACKAGE / "_configs"
    if (installed / "scenarios").is_dir():
        return installed
    raise FileNotFoundError(f"cc_rl's configs/ folder was found neither at {checkout} nor at {installed}: reinstall cc_rl")
