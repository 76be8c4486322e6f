"""``reset(seed=s)`` is a function of ``s`` alone: in a fresh process, on its first draw, and with the
compiled code's scratch buffers poisoned.

A buffer read before it is written holds whatever the heap held, which differs from process to process
and most on the first draw a process makes: the certificate's moving-body bound once read three
uninitialised floats, and a fast-sphere episode then accepted a certificate that replays into a
collision in about one fresh process in four. These tests start fresh interpreters
(``tests/fresh_draw.py``, ``tests/poison_probe.py``) because nothing inside one process can recreate
that state.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest
import yaml

from cc_rl._nb.alloc import POISON_ENV
from cc_rl.scenarios import SCENARIO_DIR, SCENARIOS

HERE = Path(__file__).parent
FRESH_PROCESSES = 20
#: The 11-point polyline the certificate is searched on lies within 0.2 mm of the env's denser body.
POLYLINE_TOLERANCE_M = 3e-4


@pytest.fixture(scope="module")
def fast_spheres(tmp_path_factory):
    """A scenario of the tests' own: `random` with spheres at 0.3 m/s, far faster than the motors."""
    data = yaml.safe_load((SCENARIO_DIR / "random.yaml").read_text())
    data["name"] = "fast-spheres"
    data["obstacles"].update(speed_m_s=[0.3, 0.3], crossing_time_s=[0.3, 2.0])
    path = tmp_path_factory.mktemp("scenario") / "fast-spheres.yaml"
    path.write_text(yaml.safe_dump(data))
    return str(path)


def _run(script, *args, env=None):
    p = subprocess.run(
        [sys.executable, str(HERE / script), *map(str, args)], capture_output=True, text=True, env=env, timeout=900, cwd=HERE
    )
    assert p.returncode == 0, p.stderr[-3000:]
    return json.loads(p.stdout.strip().splitlines()[-1])


def _fresh(jobs):
    """Each (mode, scenario, seed) in its own fresh interpreter, two at a time."""
    with ThreadPoolExecutor(2) as pool:
        return list(pool.map(lambda j: _run("fresh_draw.py", *j), jobs))


@pytest.mark.slow
@pytest.mark.parametrize("which,seed", [("fast", 0), ("transient", 2)])
def test_the_first_episode_of_a_fresh_process_is_the_same_in_every_process_and_equals_the_reference(which, seed, fast_spheres):
    scenario = fast_spheres if which == "fast" else which
    runs = _fresh([("single", scenario, seed)] * FRESH_PROCESSES)
    first = runs[0]
    for r in runs:
        assert r["env"] == first["env"] and r["env_state"] == first["env_state"] and r["obs"] == first["obs"]
    assert first["env"] == first["reference"], "the env's episode (every field, the certificate too) is the numpy reference's"
    assert first["env_state"] == first["reference_state"], "the generator is left where the reference leaves it"
    # the stored certificate keeps the margin when the env itself steps to it at the motor limit
    for r in runs:
        assert r["replay_clearance_m"] >= r["margin_m"] - POLYLINE_TOLERANCE_M


@pytest.mark.parametrize("scenario", list(SCENARIOS) + ["fast"])
def test_single_env_batched_env_and_reference_agree_on_the_first_reset_of_a_fresh_process(scenario, fast_spheres):
    scenario = fast_spheres if scenario == "fast" else scenario
    single, batched = _fresh([("single", scenario, 0), ("batched", scenario, 0)])
    assert single["env"] == batched["env"] == single["reference"]
    assert single["env_state"] == batched["env_state"] == single["reference_state"]
    assert single["obs"] == batched["obs"]
    assert single["replay_clearance_m"] >= single["margin_m"] - POLYLINE_TOLERANCE_M


@pytest.mark.slow
def test_poisoned_scratch_buffers_change_nothing(fast_spheres, tmp_path):
    """Every compiled buffer from cc_rl._nb.alloc starts as NaN, inf or -inf (NaN alone hides reads
    that a comparison then sends the safe way: the old moving-body bound was such a read; NaN and inf
    both hide a read that a minimum then ignores), and every episode, step and MPC decision is
    bit-identical to the normal build's. The poisoned build is compiled once, into a cache of its
    own, and the later poisons run from that cache (the value is not compiled in)."""

    def probe(mode):
        env = dict(os.environ)
        if mode:
            env[POISON_ENV] = mode
            env["NUMBA_CACHE_DIR"] = str(tmp_path / "numba-poisoned")  # its own cache, compiled from scratch
        return _run("poison_probe.py", fast_spheres, env=env)

    poisoned = {mode: probe(mode) for mode in ("nan", "inf", "-inf")}  # the later ones run the first's build
    normal = probe("")
    for mode, got in poisoned.items():
        assert got.pop("fill") == repr(float(mode)), f"{POISON_ENV}={mode}: the buffers hold another value"
        # the first compiles into the empty cache, the later ones load what it wrote
        assert got.pop("fill_from_cache") == (mode != "nan"), f"{POISON_ENV}={mode}: not the cache use expected"
        for key, want in normal.items():
            assert got[key] == want, f"{POISON_ENV}={mode}: {key} differs from the normal build"


def test_an_unknown_poison_is_refused_by_name():
    env = dict(os.environ, **{POISON_ENV: "zeros"})
    p = subprocess.run([sys.executable, "-c", "import cc_rl._nb.alloc"], capture_output=True, text=True, env=env)
    assert p.returncode != 0 and f"{POISON_ENV}='zeros'" in p.stderr
