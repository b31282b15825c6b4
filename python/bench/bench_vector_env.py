#!/usr/bin/env python3
"""Env steps/s of aps_rl.VectorEnv from Python (random available actions drawn in numpy, as a
user's loop would), and Policy.act_batch decisions/s.

    python3 python/bench/bench_vector_env.py [--map 2s3z] [--seconds 3] [--weights firmware/data/weights.bin]

Prints one JSON line per measurement. Env steps count every environment's step (E per call).
"""
import argparse
import json
import time
from pathlib import Path

import numpy as np

import aps_rl


def random_actions(rng, avail):
    # One available action per agent: argmax of noise over the mask, vectorised.
    noise = rng.random(avail.shape, dtype=np.float32)
    return np.where(avail, noise, -1.0).argmax(-1).astype(np.int64)


def bench_vector_env(map_name, num_envs, seconds):
    venv = aps_rl.VectorEnv(map_name, num_envs, seed=0)
    rng = np.random.default_rng(0)
    _, _, avail = venv.reset()
    calls, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        _, _, avail, *_ = venv.step(random_actions(rng, avail))
        calls += 1
    wall = time.perf_counter() - start
    return {"bench": "VectorEnv.step", "map": map_name, "num_envs": num_envs,
            "env_steps_per_s": round(calls * num_envs / wall), "calls": calls}


def bench_act_batch(weights, batch, seconds, kernels=("columns", "lanes")):
    """Decisions/s of `Policy.act_batch` for each f32 kernel choice, their calls alternating
    (one round of each per 0.1 s) so that a change of machine load hits all alike."""
    policies = {k: aps_rl.Policy.load(weights, kernels=k) for k in kernels}
    first = next(iter(policies.values()))
    rng = np.random.default_rng(0)
    obs = rng.random((batch, first.obs_dim), dtype=np.float32)
    masks = np.ones((batch, first.n_actions), dtype=bool)
    ids = (np.arange(batch) % first.n_agents).astype(np.int64)
    calls = {k: 0 for k in policies}
    busy = {k: 0.0 for k in policies}
    start = time.perf_counter()
    while time.perf_counter() - start < seconds * len(policies):
        for k, policy in policies.items():
            t0 = time.perf_counter()
            while time.perf_counter() - t0 < 0.1:
                policy.act_batch(obs, masks, ids)
                calls[k] += 1
            busy[k] += time.perf_counter() - t0
    return {"bench": "Policy.act_batch", "weights": str(weights), "batch": batch,
            "decisions_per_s": {k: round(calls[k] * batch / busy[k]) for k in policies}}


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--map", default="2s3z")
    ap.add_argument("--seconds", type=float, default=3.0)
    ap.add_argument("--weights", type=Path,
                    default=Path(__file__).resolve().parents[2] / "firmware" / "data" / "weights.bin")
    a = ap.parse_args()
    for e in (1, 16, 1024):
        print(json.dumps(bench_vector_env(a.map, e, a.seconds)))
    for b in (1, 64, 1024):
        print(json.dumps(bench_act_batch(a.weights, b, a.seconds)))


if __name__ == "__main__":
    main()
