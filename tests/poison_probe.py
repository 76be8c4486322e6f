"""Run as a script by tests/test_fresh_process.py, normally and with ``CC_RL_POISON_EMPTY`` set
(:mod:`cc_rl._nb.alloc`): prints one JSON line of digests of what the compiled code computes -- the
first episodes of every bundled scenario and of ``EXTRA_SCENARIO`` (a path, optional), single and
batched, steps of the batched env through autoresets, MPC decisions, and steps of the batched
multi-segment arm. A kernel that reads a buffer
entry before writing it prints other digests when the buffers start as NaN or inf."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import sys

import gymnasium as gym
import numpy as np

ENV_ID = "cc_rl:cc_rl/TendonArmAvoid-v1"


def h(*arrays):
    d = hashlib.sha256()
    for a in arrays:
        d.update(np.ascontiguousarray(a).tobytes())
    return d.hexdigest()[:16]


def spec_digest(spec):
    return h(*(np.asarray(getattr(spec, f.name)) for f in dataclasses.fields(spec)))


def main(extra):
    from cc_rl.policies import make_policy
    from cc_rl.scenarios import SCENARIOS

    out = {}
    for sc in list(SCENARIOS) + ([extra] if extra else []):
        env = gym.make(ENV_ID, scenario=sc)
        obs, _ = env.reset(seed=3)
        rows = [h(obs), spec_digest(env.unwrapped.episode)]
        venv = gym.make_vec(ENV_ID, num_envs=4, scenario=sc)
        vobs, _ = venv.reset(seed=3)
        rows += [h(vobs), *(spec_digest(s) for s in venv.unwrapped.episodes)]
        rng = np.random.default_rng(0)
        for _ in range(60):  # random actions: collisions end episodes, so the batch autoresets
            vobs, rew, term, trunc, info = venv.step(rng.uniform(-1, 1, (4, 3)).astype(np.float32))
            rows.append(h(vobs, rew, term, trunc, info["clearance_m"]))
        out[str(sc)] = rows
    env = gym.make(ENV_ID, scenario="transient")
    mpc = make_policy("mpc", env)
    obs, _ = env.reset(seed=5)
    acts, start = [], True
    for _ in range(6):
        a, _ = mpc.predict(obs, episode_start=np.array([start]))
        start = False
        acts.append(np.asarray(a))
        obs, *_ = env.step(a)
    out["mpc"] = h(*acts)
    # the batched multi-segment arm: every tracker, the tip's alone with readings missing, three segments
    distal = {"rest_length_m": 0.07, "tendon_min_m": 0.06, "tendon_max_m": 0.08, "max_tendon_speed_m_s": 0.012}
    for name, kw in (
        ("all", {"segments": 2}),
        ("tip", {"segments": 2, "trackers": [1], "missing_reading_prob": 0.3}),
        ("three", {"segments": 3, "segment_arms": [None, None, distal], "max_obstacles": 1}),
    ):
        venv = gym.make_vec("cc_rl:cc_rl/MultiSegmentArmAvoidResidual-v1", num_envs=3, **kw)
        vobs, _ = venv.reset(seed=3)
        rows = [h(vobs)]
        rng = np.random.default_rng(0)
        for _ in range(40):
            vobs, rew, term, trunc, info = venv.step(rng.uniform(-1, 1, (3, 3 * kw["segments"])).astype(np.float32))
            rows.append(h(vobs, rew, term, trunc, info["clearance_m"], info["est_tip_error_m"]))
        out["multi-segment-" + name] = rows
    from cc_rl._nb import alloc

    if alloc.MODE:  # what a cached kernel's fresh buffer holds: this run's poison (not compiled in)
        out["fill"] = repr(float(alloc.fresh_fill()))
        out["fill_from_cache"] = sum(alloc.fresh_fill.stats.cache_hits.values()) > 0
    print(json.dumps(out))


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else None)
