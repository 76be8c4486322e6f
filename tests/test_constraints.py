"""The two lock files: constraints.txt (what cc_rl is tested with) and constraints-rllib.txt (the same
pins with the Gymnasium RLlib needs, which is the lowest cc_rl supports)."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Dict

ROOT = Path(__file__).resolve().parents[1]


def _pins(name: str) -> Dict[str, str]:
    pins: Dict[str, str] = {}
    for line in (ROOT / name).read_text().splitlines():
        if not line.strip() or line.startswith("#"):
            continue
        m = re.fullmatch(r"([A-Za-z0-9_.\-]+)==(\S+)", line.strip())
        assert m, f"{name}: not an exact pin: {line!r}"
        key = re.sub(r"[-_.]+", "-", m.group(1)).lower()
        assert key not in pins, f"{name}: {m.group(1)} pinned twice"
        pins[key] = m.group(2)
    return pins


def _gymnasium_floor() -> str:
    m = re.search(r'"gymnasium>=([0-9.]+)"', (ROOT / "pyproject.toml").read_text())
    assert m, "pyproject.toml: no gymnasium>= requirement"
    return m.group(1)


def test_the_rllib_lock_is_the_main_lock_with_only_gymnasium_changed():
    base, rllib = _pins("constraints.txt"), _pins("constraints-rllib.txt")
    changed = {k: (v, rllib.get(k)) for k, v in base.items() if rllib.get(k) != v}
    assert set(changed) == {"gymnasium"}, f"constraints-rllib.txt drifted from constraints.txt: {changed}"
    assert "ray" in rllib and "dm-tree" in rllib  # what ray[rllib] adds is pinned too


def test_the_lowest_supported_gymnasium_is_the_one_the_rllib_lock_pins_and_ci_tests():
    floor = _gymnasium_floor()
    assert _pins("constraints-rllib.txt")["gymnasium"] == floor
    assert tuple(map(int, _pins("constraints.txt")["gymnasium"].split("."))) > tuple(map(int, floor.split(".")))
    ci = (ROOT / ".ci" / "run").read_text()
    assert "constraints-rllib.txt" in ci and "GYMNASIUM_FLOOR" in ci  # the env tests run on the floor
