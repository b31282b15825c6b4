"""Training from Python: the trainer's loop on a PettingZoo env (ours, wrapped, must give the
same run as the native simulator; mpe2's simple_spread must beat the random policy), resume,
export to the runtime, and clear errors."""

import json
from pathlib import Path

import numpy as np
import pytest
from gymnasium import spaces

import aps_rl

# A tiny budget on the two-step game (as the Rust end-to-end tests use).
TWO_STEP = dict(
    t_max=4000, batch_size=32, buffer_size=500, epsilon_anneal_time=2000, test_interval=500,
    log_interval=500, target_update_interval=50, test_nepisode=8, save_model_interval=2000,
    final_test_nepisode=16,
)


def metrics(run):
    return [json.loads(line) for line in Path(run["run_dir"], "metrics.jsonl").read_text().splitlines()]


def wrapped(map_name):
    """Our simulator as a PettingZoo env: a user's env as far as `train` can tell."""
    limit = aps_rl.Env(map_name).episode_limit
    return dict(env_fn=lambda: aps_rl.parallel_env(map_name), episode_limit=limit,
                team_reward="mean")  # every agent gets the team reward: the mean is that reward


@pytest.mark.parametrize("map_name,algo,t_max,extra", [
    ("two_step", "qmix", 4000, {}),
    ("two_step", "mappo", 4000, {"ppo_rollout_episodes": 16}),  # on-policy: sampled actions
    ("3m", "aps", 1500, {}),
])
def test_a_wrapped_simulator_trains_exactly_as_the_native_one(tmp_path, map_name, algo, t_max, extra):
    cfg = dict(TWO_STEP, t_max=t_max, seed=3, algo=algo, **extra)
    native = aps_rl.train(map_name, runs_dir=str(tmp_path / "native"), **cfg)
    w = wrapped(map_name)
    via_pz = aps_rl.train(w.pop("env_fn"), name=f"pz_{map_name}", runs_dir=str(tmp_path / "pz"),
                          **w, **cfg)
    assert Path(via_pz["run_dir"]).name.startswith(f"pz_{map_name}__{algo}__seed3__")
    assert metrics(via_pz) == metrics(native)  # same episodes, updates and tests, line for line
    assert via_pz["t_env"] >= t_max and via_pz["final_test_win"] == native["final_test_win"]
    if map_name == "two_step":
        assert native["final_test_win"] == 1.0  # QMIX and MAPPO solve it, through either path


def test_resume_continues_a_pettingzoo_run_and_export_feeds_the_runtime(tmp_path):
    w = wrapped("two_step")
    env_fn = w.pop("env_fn")
    first = aps_rl.train(env_fn, algo="qmix", runs_dir=str(tmp_path), **w, **dict(TWO_STEP, t_max=2000))
    assert first["t_env"] >= 2000
    done = aps_rl.resume(env_fn, first["run_dir"], t_max=4000, **w)
    assert done["run_dir"] == first["run_dir"] and done["t_env"] >= 4000
    assert done["final_test_win"] == 1.0
    weights = tmp_path / "weights.bin"
    exported = aps_rl.export_weights(done["run_dir"], str(weights))
    assert exported["bytes"] == weights.stat().st_size
    policy = aps_rl.Policy.load(str(weights))
    # The exported greedy policy plays the optimum of the two-step game in the runtime.
    env = aps_rl.parallel_env("two_step")
    obs, infos = env.reset(seed=0)
    ret = 0.0
    while env.agents:
        acts = {a: policy.act(obs[a], infos[a]["action_mask"].astype(bool), i)
                for i, a in enumerate(env.possible_agents)}
        obs, rew, _, _, infos = env.step(acts)
        ret += next(iter(rew.values()))
    assert ret == 8.0


# simple_spread (mpe2): 3 agents, 25 steps, team return = the sum of the agents' rewards.
# Measured on this machine (docs/python.md): the uniform random policy returns -81.0 ± 22.9
# (200 episodes; ± 2.9 for a 64-episode mean); VDN with the config below, 200k env steps,
# final evaluation of 64 episodes: -64.8, -60.9, -61.0 (seeds 0, 1, 2). The bar, 10 above the
# random mean, is 3 standard errors of the random mean and 3.8 below the worst seed.
SPREAD_RANDOM_RETURN = -81.0
SPREAD_MARGIN = 10.0


def spread():
    simple_spread_v4 = pytest.importorskip("mpe2.simple_spread_v4")
    return simple_spread_v4.parallel_env(max_cycles=25)


def test_vdn_on_mpe2_simple_spread_beats_the_random_policy(tmp_path):
    pytest.importorskip("mpe2")
    run = aps_rl.train(spread, algo="vdn", t_max=200_000, seed=0, runs_dir=str(tmp_path),
                       epsilon_anneal_time=50_000, reward_scale=0.1, test_interval=50_000,
                       test_nepisode=16, final_test_nepisode=64)
    final = [m for m in metrics(run) if "final_test_return_mean" in m][-1]
    assert Path(run["run_dir"]).name.startswith("simple_spread_v4__vdn__seed0__")
    assert final["final_test_return_mean"] > SPREAD_RANDOM_RETURN + SPREAD_MARGIN, final


class ContinuousEnv:
    """A ParallelEnv with a Box action space, which Q-learning cannot use."""
    metadata = {"name": "continuous"}
    possible_agents = ["a"]

    def action_space(self, agent):
        return spaces.Box(-1, 1, (2,))

    def observation_space(self, agent):
        return spaces.Box(-1, 1, (3,))


class Boom(Exception):
    pass


class ExplodingEnv:
    """Steps fine for a while, then raises its own exception."""
    metadata = {"name": "exploding"}
    possible_agents = ["a", "b"]

    def __init__(self):
        self.agents, self.calls = [], 0

    def action_space(self, agent):
        return spaces.Discrete(2)

    def observation_space(self, agent):
        return spaces.Box(-1, 1, (3,))

    def reset(self, seed=None, options=None):
        self.agents = list(self.possible_agents)
        return {a: np.zeros(3, np.float32) for a in self.agents}, {a: {} for a in self.agents}

    def step(self, actions):
        self.calls += 1
        if self.calls > 50:
            raise Boom("the simulator broke")
        obs = {a: np.ones(3, np.float32) for a in self.agents}
        return obs, {a: 0.0 for a in self.agents}, {a: False for a in self.agents}, \
            {a: False for a in self.agents}, {a: {} for a in self.agents}


def test_bad_environments_and_configs_are_clear_python_errors(tmp_path):
    with pytest.raises(ValueError, match="Discrete"):
        aps_rl.train(ContinuousEnv, runs_dir=str(tmp_path), episode_limit=10)
    with pytest.raises(ValueError, match="max_cycles"):
        aps_rl.train(ExplodingEnv, runs_dir=str(tmp_path))
    with pytest.raises(ValueError, match="no_such_key"):
        aps_rl.train(ExplodingEnv, runs_dir=str(tmp_path), episode_limit=10, no_such_key=1)
    with pytest.raises(ValueError, match="no_such_map"):
        aps_rl.train("no_such_map", runs_dir=str(tmp_path))
    with pytest.raises(ValueError, match="team_reward"):
        aps_rl.train(ExplodingEnv, runs_dir=str(tmp_path), episode_limit=10, team_reward="max")
    with pytest.raises(ZeroDivisionError):
        aps_rl.train(lambda: 1 / 0, runs_dir=str(tmp_path), episode_limit=10)
    # The env's own exception, raised mid-run on the trainer's threads, reaches the caller.
    with pytest.raises(Boom, match="the simulator broke"):
        aps_rl.train(ExplodingEnv, algo="qmix", runs_dir=str(tmp_path), episode_limit=10,
                     t_max=10_000)
