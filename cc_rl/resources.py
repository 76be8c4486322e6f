"""Where the bundled YAML lives: the data package ``cc_rl.configs``.

The repository keeps user-facing YAML at the top level (``configs/scenarios``, ``configs/hyperparams``,
``configs/tuned_planner.yaml``); ``pyproject.toml`` maps that folder to the package ``cc_rl.configs``,
so an editable install finds it in the checkout and a wheel install inside the installed package,
both through the import system (:func:`config_dir`, the one place that locates it).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any


def config_dir() -> Path:
    """The folder holding ``scenarios/``, ``hyperparams/`` and ``tuned_planner.yaml``: the package
    ``cc_rl.configs`` (the checkout's ``configs/`` in an editable install)."""
    from importlib.resources import files

    try:
        return Path(str(files("cc_rl.configs")))
    except ModuleNotFoundError:  # an install made before configs/ became cc_rl.configs, or no install
        raise FileNotFoundError(
            "cc_rl's configs (the package cc_rl.configs) are not installed: reinstall cc_rl (pip install -c constraints.txt -e .)"
        ) from None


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
