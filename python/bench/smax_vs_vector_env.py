#!/usr/bin/env python3
"""aps_rl.VectorEnv against JaxMARL's SMAX (jax on CPU) on the same map, in one script.

    pip install jax jaxmarl          # in its own virtual environment, beside the aps_rl wheel
    python3 python/bench/smax_vs_vector_env.py [--map 2s3z] [--seconds 3]

For E = 1, 16 and 1024 environments, each side steps with random available actions and
auto-reset, called from a Python loop as a user's training loop would:
- aps_rl: `VectorEnv.step` (actions drawn in numpy from the returned masks);
- JaxMARL: `HeuristicEnemySMAX`, one `jax.jit(jax.vmap(step))` call per step with the action
  sampling inside the jitted function (`block_until_ready` each call);
- JaxMARL scan: the same step under `lax.scan`, 100 steps per call (JAX's strongest mode, no
  Python in the loop).
Prints one JSON line per (side, E) and the ratios.
"""
import argparse
import json
import time

import numpy as np

import aps_rl


def timed(step_once, seconds, steps_per_call):
    step_once()  # warm-up / compile (twice: the first output's dtypes can differ from the
    step_once()  # initial state's, which compiles once more)
    calls, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        step_once()
        calls += 1
    return calls * steps_per_call / (time.perf_counter() - start)


def ours(map_name, num_envs, seconds):
    venv = aps_rl.VectorEnv(map_name, num_envs, seed=0)
    rng = np.random.default_rng(0)
    box = {"avail": venv.reset()[2]}

    def step_once():
        noise = rng.random(box["avail"].shape, dtype=np.float32)
        actions = np.where(box["avail"], noise, -1.0).argmax(-1).astype(np.int64)
        box["avail"] = venv.step(actions)[2]

    return timed(step_once, seconds, num_envs)


def jaxmarl_side(map_name, num_envs, seconds):
    import jax
    import jax.numpy as jnp
    import jaxmarl
    from jaxmarl.environments.smax import map_name_to_scenario

    env = jaxmarl.make("HeuristicEnemySMAX", scenario=map_name_to_scenario(map_name))
    agents = env.agents

    def sample(key, state):
        avail = env.get_avail_actions(state)
        keys = jax.random.split(key, len(agents))
        return {a: jax.random.categorical(k, jnp.log(avail[a].astype(jnp.float32)))
                for a, k in zip(agents, keys)}

    def one(key, state):
        k_act, k_step = jax.random.split(key)
        _, state, _, _, _ = env.step(k_step, state, sample(k_act, state))
        return state

    keys = jax.random.split(jax.random.PRNGKey(0), num_envs)
    _, states = jax.vmap(env.reset)(keys)
    step = jax.jit(jax.vmap(one))
    box = {"state": states, "key": jax.random.PRNGKey(1)}

    def step_once():
        box["key"], k = jax.random.split(box["key"])
        box["state"] = step(jax.random.split(k, num_envs), box["state"])
        jax.block_until_ready(box["state"])

    per_call = timed(step_once, seconds, num_envs)

    def scan_body(carry, _):
        key, state = carry
        key, k = jax.random.split(key)
        return (key, jax.vmap(one)(jax.random.split(k, num_envs), state)), None

    scan = jax.jit(lambda c: jax.lax.scan(scan_body, c, None, length=100)[0])
    box2 = {"carry": (jax.random.PRNGKey(2), states)}

    def scan_once():
        box2["carry"] = scan(box2["carry"])
        jax.block_until_ready(box2["carry"])

    return per_call, timed(scan_once, seconds, 100 * num_envs)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--map", default="2s3z")
    ap.add_argument("--seconds", type=float, default=3.0)
    ap.add_argument("--envs", type=int, nargs="+", default=[1, 16, 1024])
    a = ap.parse_args()
    for e in a.envs:
        mine = ours(a.map, e, a.seconds)
        jax_call, jax_scan = jaxmarl_side(a.map, e, a.seconds)
        print(json.dumps({"map": a.map, "num_envs": e, "aps_rl_steps_per_s": round(mine),
                          "jaxmarl_steps_per_s": round(jax_call), "jaxmarl_scan_steps_per_s": round(jax_scan),
                          "ratio": round(mine / jax_call, 1), "ratio_vs_scan": round(mine / jax_scan, 1)}),
              flush=True)


if __name__ == "__main__":
    main()
