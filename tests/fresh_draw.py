"""Run as a script by tests/test_fresh_process.py: the FIRST episode a fresh process draws.

``python tests/fresh_draw.py single|batched SCENARIO SEED`` makes one env (a single env, or a batched
env of two arms), resets it with ``SEED`` before anything else in the process has computed a
certificate, and prints one JSON line: a digest of every ``EpisodeSpec`` field of the env's episode
(arm 0), the episode generator's state afterwards, the first observation's digest, the numpy
reference's digest and state for the same seed, and the lowest clearance of the episode's certificate
replayed with the env's own stepping.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import sys

import gymnasium as gym
import numpy as np

ENV_ID = "cc_rl:cc_rl/TendonArmAvoid-v1"


def digest(spec):
    def h(a):
        return hashlib.sha256(np.ascontiguousarray(a).tobytes()).hexdigest()[:16]

    return {f.name: h(getattr(spec, f.name)) for f in dataclasses.fields(spec)}


def replay_certificate(scenario, seed, cert):
    """Steps a new env on the same episode towards the certificate ``cert`` at the motor limit (and holds it there), reading the
    truth through the documented privileged path; returns the lowest ``info['clearance_m']``."""
    from cc_rl.rollout import privileged_state

    env = gym.make(ENV_ID, scenario=scenario)
    env.reset(seed=seed)
    base = env.unwrapped
    vstep = base.arm.max_tendon_speed_m_s * base.arm.dt_s
    lowest = np.inf
    for _ in range(base.sim.max_episode_steps):
        q = np.asarray(privileged_state(base)["q_true"], dtype=np.float64)
        a = np.clip((cert - q) / vstep, -1.0, 1.0).astype(np.float32)
        _, _, terminated, truncated, info = env.step(a)
        lowest = min(lowest, float(info["clearance_m"]))
        if terminated or truncated:
            break
    return lowest


def main(mode, scenario, seed):
    from cc_rl.scenarios import load_scenario
    from cc_rl.scenarios.reference import reference_sample

    if mode == "single":
        env = gym.make(ENV_ID, scenario=scenario)
        obs, _ = env.reset(seed=seed)
        base = env.unwrapped
        spec, rng = base.episode, base.np_random
    else:
        env = gym.make_vec(ENV_ID, num_envs=2, scenario=scenario)
        obs, _ = env.reset(seed=seed)
        base = env.unwrapped
        spec, rng, obs = base.episodes[0], base.env_np_randoms[0], obs[0]
    sc = load_scenario(scenario)
    ref_rng = np.random.default_rng(seed)
    ref, _ = reference_sample(ref_rng, sc, base.arm, base.sensor, base.sim.max_episode_steps, base.sim.max_obstacles)
    out = {
        "env": digest(spec),
        "env_state": rng.bit_generator.state["state"],
        "obs": hashlib.sha256(np.asarray(obs).tobytes()).hexdigest()[:16],
        "certificate": spec.certificate_q.tolist(),
        "reference": digest(ref),
        "reference_state": ref_rng.bit_generator.state["state"],
        "replay_clearance_m": replay_certificate(scenario, seed, spec.certificate_q),
        "margin_m": sc.avoid_margin_m,
    }
    print(json.dumps(out, default=str))


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2], int(sys.argv[3]))
