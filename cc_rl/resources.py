"""Where the bundled YAML lives: ``configs/`` of a source checkout, or its copy inside an installed wheel.

The repository keeps user-facing YAML at the top level (``configs/scenarios``, ``configs/hyperparams``,
``configs/tuned_planner.yaml``); ``pyproject.toml`` ships the same folder as ``cc_rl/_configs`` so that a
plain ``pip install`` (not only an editable one) finds the scenarios.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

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


def read_yaml(path: Path, what: str) -> Any:
    """The YAML document in ``path``; ``ValueError`` naming ``what`` and the file when it cannot be
    read, is not UTF-8 text (e.g. a binary file) or is not valid YAML."""
    import yaml

    try:
        text = Path(path).read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise ValueError(f"{what} {path} is not a text file (not UTF-8); expected YAML") from None
    except OSError as e:
        raise ValueError(f"{what} {path} cannot be read: {e.strerror or type(e).__name__}") from None
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as e:
        raise ValueError(f"{what} {path} is not valid YAML: {' '.join(str(e).split())}") from None
