"""Env steps/s of `aps_rl.train` on mpe2's simple_spread_v4 against the env's own speed.

    python3 python/bench/train_throughput.py [--steps 30000] [--algo vdn]

Prints one JSON line: the env alone (a Python loop of random actions, the ceiling for any
trainer that steps a Python env on one thread), and the whole training loop (acting through
the GIL-taking adapter, replay, updates on the other core; tests and final evaluation off).
"""

import argparse
import json
import tempfile
import time

import numpy as np
from mpe2 import simple_spread_v4

import aps_rl


def make():
    return simple_spread_v4.parallel_env(max_cycles=25)


def env_alone(steps):
    env, rng, done = make(), np.random.default_rng(0), 0
    t = time.perf_counter()
    episode = 0
    while done < steps:
        env.reset(seed=episode)
        episode += 1
        while env.agents:
            env.step({a: int(rng.integers(5)) for a in env.agents})
            done += 1
    return done / (time.perf_counter() - t)


def train(steps, algo):
    with tempfile.TemporaryDirectory() as runs:
        run = aps_rl.train(make, algo=algo, t_max=steps, seed=0, runs_dir=runs,
                           test_interval=10**9, test_nepisode=1, final_test_nepisode=0,
                           epsilon_anneal_time=steps // 4)
    return run["t_env"] / run["wall_s"]


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--steps", type=int, default=30_000)
    p.add_argument("--algo", default="vdn")
    a = p.parse_args()
    alone = env_alone(a.steps)
    trained = train(a.steps, a.algo)
    print(json.dumps({"env": "simple_spread_v4", "algo": a.algo, "steps": a.steps,
                      "env_alone_steps_per_s": round(alone), "train_steps_per_s": round(trained),
                      "ratio": round(trained / alone, 3)}))


if __name__ == "__main__":
    main()
