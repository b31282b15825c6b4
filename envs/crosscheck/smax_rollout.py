#!/usr/bin/env python
"""Reference rollouts of JaxMARL's HeuristicEnemySMAX, for cross-checking the Rust skirmish env.

Prints one JSON line per (map, policy):
  {"map":..., "policy":..., "episodes":N, "win_rate":..., "mean_return":...,
   "mean_len":..., "timeout_frac":...}

  return  = sum of ally_0's rewards over the first episode (all allies get the same reward)
  len     = env steps until dones["__all__"] (first done only)
  win     = all enemies dead with at least one ally alive at the terminal step
            (the SMAXLogWrapper rule, terminal reward >= 1.0, is also computed; a
            disagreement count goes to stderr)
  timeout = episode ended with neither team wiped out (i.e. hit the step limit)

Policies: random   - uniform over env.get_avail_actions
          stop     - always action 4
          heuristic- allies driven by create_heuristic_policy(env, team=0) (mirror match)

Usage: python smax_rollout.py --map 3m --policy random [--episodes 1024] [--seed 0]
       (--map / --policy also accept comma-separated lists; one JSON line each)
       --dims prints observation sizes for a few maps and exits.
"""
import argparse
import json
import os
import sys

os.environ.setdefault("XLA_FLAGS", "--xla_force_host_platform_device_count=1")
os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax
import jax.numpy as jnp

# jaxmarl prints "Importing submoduled environments..." to stdout on import (and some
# import on the way rebinds sys.stdout, so contextlib.redirect_stdout is not enough):
# send fd 1 to stderr while importing so that stdout carries only the JSON lines.
sys.stdout.flush()
_saved_stdout_fd = os.dup(1)
os.dup2(2, 1)
try:
    import jaxmarl
    from jaxmarl.environments.smax import map_name_to_scenario
    from jaxmarl.environments.smax.heuristic_enemy import (
        create_heuristic_policy,
        get_heuristic_policy_initial_state,
    )
finally:
    sys.stdout.flush()
    os.dup2(_saved_stdout_fd, 1)
    os.close(_saved_stdout_fd)

# One episode never exceeds max_steps + 1 = 101 env steps in SMAX (done is computed
# from the step counter *before* it is incremented).
MAX_LEN = 101


def make_env(map_name):
    return jaxmarl.make(
        "HeuristicEnemySMAX",
        scenario=map_name_to_scenario(map_name),
        # defaults spelled out for clarity:
        see_enemy_actions=True,
        walls_cause_death=True,
        attack_mode="closest",
    )


def build_rollout(env, policy, num_steps):
    agents = env.agents  # ally_0 .. ally_{n-1}
    n_allies = env.num_allies
    n_enemies = env.num_enemies
    stop_action = env.num_movement_actions - 1  # == 4

    if policy == "heuristic":
        ally_policy = create_heuristic_policy(env, 0, shoot=True, attack_mode="closest")

    def init_policy_state():
        return jax.tree.map(
            lambda *xs: jnp.stack(xs),
            *([get_heuristic_policy_initial_state()] * n_allies),
        )

    def act(key, obs, env_state, pstate):
        if policy == "stop":
            return {a: jnp.int32(stop_action) for a in agents}, pstate
        if policy == "random":
            avail = env.get_avail_actions(env_state)
            keys = jax.random.split(key, n_allies)
            acts = {}
            for i, a in enumerate(agents):
                logits = jnp.where(avail[a] > 0, 0.0, -jnp.inf)
                acts[a] = jax.random.categorical(keys[i], logits).astype(jnp.int32)
            return acts, pstate
        if policy == "heuristic":
            keys = jax.random.split(key, n_allies)
            ally_obs = jnp.stack([obs[a] for a in agents])
            acts_arr, pstate = jax.vmap(ally_policy)(keys, pstate, ally_obs)
            return {a: acts_arr[i].astype(jnp.int32) for i, a in enumerate(agents)}, pstate
        raise ValueError(policy)

    def one_episode(key):
        key, rkey = jax.random.split(key)
        obs, state = env.reset(rkey)
        pstate = init_policy_state()
        carry0 = dict(
            key=key,
            obs=obs,
            state=state,
            pstate=pstate,
            finished=jnp.bool_(False),
            ret=jnp.float32(0.0),
            length=jnp.int32(0),
            win=jnp.bool_(False),
            win_reward_rule=jnp.bool_(False),
            loss=jnp.bool_(False),
            neither_wiped=jnp.bool_(False),
        )

        def body(c, _):
            key, akey, skey = jax.random.split(c["key"], 3)
            actions, pstate = act(akey, c["obs"], c["state"], c["pstate"])
            # step_env = no auto-reset; we only keep stats of the first episode and
            # freeze the accounting afterwards (auto-reset would not change them).
            obs, state, rewards, dones, _ = env.step_env(skey, c["state"], actions)
            r = rewards[agents[0]]
            alive = state.state.unit_alive
            allies_dead = jnp.all(~alive[:n_allies])
            enemies_dead = jnp.all(~alive[n_allies:])
            done = dones["__all__"]
            live = ~c["finished"]
            first_done = live & done
            nc = dict(
                key=key,
                obs=obs,
                state=state,
                pstate=pstate,
                finished=c["finished"] | done,
                ret=c["ret"] + jnp.where(live, r, 0.0),
                length=c["length"] + live.astype(jnp.int32),
                win=jnp.where(first_done, enemies_dead & ~allies_dead, c["win"]),
                win_reward_rule=jnp.where(first_done, r >= 1.0, c["win_reward_rule"]),
                loss=jnp.where(first_done, allies_dead, c["loss"]),
                neither_wiped=jnp.where(
                    first_done, ~allies_dead & ~enemies_dead, c["neither_wiped"]
                ),
            )
            return nc, None

        c, _ = jax.lax.scan(body, carry0, None, length=num_steps)
        return dict(
            finished=c["finished"],
            ret=c["ret"],
            length=c["length"],
            win=c["win"],
            win_reward_rule=c["win_reward_rule"],
            loss=c["loss"],
            neither_wiped=c["neither_wiped"],
        )

    return jax.jit(jax.vmap(one_episode))


def run(map_name, policy, episodes, seed):
    env = make_env(map_name)
    rollout = build_rollout(env, policy, MAX_LEN + 1)  # +1 so an unfinished episode is visible
    keys = jax.random.split(jax.random.PRNGKey(seed), episodes)
    out = jax.device_get(rollout(keys))
    n = episodes
    finished = out["finished"]
    if not finished.all():
        print(f"WARNING {map_name}/{policy}: {int((~finished).sum())} episodes did not finish "
              f"within {MAX_LEN + 1} steps", file=sys.stderr)
    win = out["win"]
    loss = out["loss"]
    # timeout = neither team wiped out at the terminal step (i.e. the step limit hit).
    # A draw (both teams wiped in the same step) is neither a win nor a timeout.
    timeout = finished & out["neither_wiped"]
    bad = int((timeout & (out["length"] != MAX_LEN)).sum())
    if bad:
        print(f"NOTE {map_name}/{policy}: {bad} timeouts with length != {MAX_LEN}", file=sys.stderr)
    disagree = int((out["win"] != out["win_reward_rule"]).sum())
    if disagree:
        print(f"NOTE {map_name}/{policy}: win rule (enemies dead & ally alive) and reward>=1.0 "
              f"rule disagree on {disagree} episodes", file=sys.stderr)
    res = {
        "map": map_name,
        "policy": policy,
        "episodes": n,
        "win_rate": float(win.mean()),
        "mean_return": float(out["ret"].mean()),
        "mean_len": float(out["length"].mean()),
        "timeout_frac": float(timeout.mean()),
    }
    return res, out


def print_dims():
    for m in ["3m", "2s3z", "5m_vs_6m", "3s_vs_5z", "8m"]:
        env = make_env(m)
        obs, _ = env.reset(jax.random.PRNGKey(0))
        print(json.dumps({
            "map": m,
            "obs_dim": int(obs["ally_0"].shape[-1]),
            "obs_space": int(env.observation_spaces["ally_0"].shape[0]),
            "unit_features": len(env._env.unit_features),
            "own_features": len(env._env.own_features),
            "world_state_dim": int(obs["world_state"].shape[-1]),
            "n_actions_ally": int(env.action_spaces["ally_0"].n),
        }))


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--map", default="3m")
    p.add_argument("--policy", default="random")
    p.add_argument("--episodes", type=int, default=1024)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--dims", action="store_true")
    p.add_argument("--se", action="store_true",
                   help="also print standard errors (and loss/draw rates) as JSON to stderr")
    a = p.parse_args()
    if a.dims:
        print_dims()
        return
    for m in a.map.split(","):
        for pol in a.policy.split(","):
            res, out = run(m, pol, a.episodes, a.seed)
            print(json.dumps(res, separators=(",", ":")), flush=True)
            if a.se:
                import numpy as np
                n = a.episodes
                se = lambda x: float(np.std(np.asarray(x, dtype=np.float64), ddof=1) / np.sqrt(n))
                timeout = out["finished"] & out["neither_wiped"]
                print(json.dumps({"map": m, "policy": pol, "se_win_rate": se(out["win"]),
                                  "se_mean_return": se(out["ret"]), "se_mean_len": se(out["length"]),
                                  "se_timeout_frac": se(timeout),
                                  # all allies dead at the end (losses and draws)
                                  "allies_wiped_rate": float(out["loss"].mean())}),
                      file=sys.stderr, flush=True)


if __name__ == "__main__":
    main()
