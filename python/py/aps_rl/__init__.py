"""APS's simulators as PettingZoo environments, and its no_std runtime's policies.

    import aps_rl
    env = aps_rl.parallel_env("3m", seed=0)          # a PettingZoo ParallelEnv
    venv = aps_rl.VectorEnv("2s3z", num_envs=16, seed=0)
    policy = aps_rl.Policy.load("weights.bin")       # f32 or int8, as exported by `export`
    run = aps_rl.train(lambda: simple_spread_v4.parallel_env(), algo="qmix", t_max=50_000)
    aps_rl.export_weights(run["run_dir"], "weights.bin")

Everything runs in Rust (`aps_rl._core`): the simulators of the `envs` crate, the policy
of the `runtime` crate and the trainer's loop (`train`, `resume`, `export_weights`), the same
code the `trainer` binary learns with and a robot runs. `train` takes a function returning a
PettingZoo ``ParallelEnv`` with discrete actions, or one of our map names; see its docstring
and docs/python.md for how PettingZoo's conventions map to SMAC's.
"""

from __future__ import annotations

import functools
from typing import Any, Dict, Optional

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from . import _core
from ._core import Env, Policy, VectorEnv, episode_seed, export_weights, map_names, resume, train

__all__ = [
    "Env",
    "ParallelApsEnv",
    "Policy",
    "VectorEnv",
    "episode_seed",
    "export_weights",
    "map_names",
    "parallel_env",
    "resume",
    "train",
]


class ParallelApsEnv(ParallelEnv):
    """One of our maps as a PettingZoo ``ParallelEnv``.

    Agents are ``"agent_0"`` … ``"agent_{n-1}"``. They share the team reward; all of them
    terminate (or are truncated at the episode limit) together, SMAC-style, so ``agents``
    empties only at the end of an episode. A dead unit stays an agent whose only available
    action is the no-op. Each agent's action mask is ``infos[agent]["action_mask"]`` (int8,
    1 = available), and ``infos[agent]`` also holds ``battle_won``, ``dead_allies`` and
    ``dead_enemies``. ``state()`` is the global state for centralised training;
    ``render()`` returns the ASCII frame.

    Seeding: ``reset(seed=s)`` starts an episode from seed ``s``; each later ``reset()``
    without a seed uses the next integer. With no seed ever given the first episode uses
    the constructor's ``seed`` (``None`` means 0), so runs are reproducible.
    """

    metadata = {"render_modes": ["ansi"], "name": "aps_rl", "is_parallelizable": True}

    def __init__(self, map_name: str, seed: Optional[int] = None, render_mode: Optional[str] = None,
                 **env_args: str):
        if render_mode not in (None, "ansi"):
            raise ValueError(f"render_mode {render_mode!r}: only 'ansi' is supported")
        self.render_mode = render_mode
        self._env = _core.Env(map_name, env_args or None)
        self.map_name = map_name
        n = self._env.n_agents
        self.possible_agents = [f"agent_{i}" for i in range(n)]
        self.agents = []
        self._index = {a: i for i, a in enumerate(self.possible_agents)}
        self._obs_space = spaces.Box(-np.inf, np.inf, (self._env.obs_dim,), np.float32)
        self._act_space = spaces.Discrete(self._env.n_actions)
        self.state_space = spaces.Box(-np.inf, np.inf, (self._env.state_dim,), np.float32)
        self._next_seed = 0 if seed is None else int(seed)
        self._running = False

    @functools.lru_cache(maxsize=None)
    def observation_space(self, agent: str) -> spaces.Space:
        return self._obs_space

    @functools.lru_cache(maxsize=None)
    def action_space(self, agent: str) -> spaces.Space:
        return self._act_space

    def _observations(self) -> Dict[str, np.ndarray]:
        obs = self._env.obs()
        return {a: obs[self._index[a]] for a in self.agents}

    def _infos(self, step_info: Optional[Dict[str, Any]] = None) -> Dict[str, Dict[str, Any]]:
        masks = self._env.avail().astype(np.int8)
        infos = {}
        for a in self.possible_agents if step_info is not None else self.agents:
            info = {"action_mask": masks[self._index[a]]}
            if step_info:
                info.update(step_info)
            infos[a] = info
        return infos

    def reset(self, seed: Optional[int] = None, options: Optional[dict] = None):
        if seed is not None:
            self._next_seed = int(seed)
        self._env.reset(self._next_seed)
        self._next_seed += 1
        self.agents = list(self.possible_agents)
        self._running = True
        return self._observations(), self._infos()

    def step(self, actions: Dict[str, int]):
        if not self._running:
            raise RuntimeError("step() after the episode ended: call reset() first")
        missing = [a for a in self.agents if a not in actions]
        if missing:
            raise ValueError(f"no action for {missing}")
        joint = [int(actions[a]) for a in self.agents]
        reward, terminated, truncated, info = self._env.step(joint)
        live = list(self.agents)
        obs = {a: o for a, o in zip(live, self._env.obs())}
        infos = {a: i for a, i in self._infos(info).items() if a in live}
        rewards = {a: float(reward) for a in live}
        terms = {a: bool(terminated) for a in live}
        truncs = {a: bool(truncated) and not terminated for a in live}
        if terminated or truncated:
            self.agents = []
            self._running = False
        return obs, rewards, terms, truncs, infos

    def state(self) -> np.ndarray:
        return self._env.state()

    def render(self) -> Optional[str]:
        return self._env.render()

    def close(self) -> None:
        pass


def parallel_env(map_name: str, seed: Optional[int] = None, render_mode: Optional[str] = None,
                 **env_args: str) -> ParallelApsEnv:
    """A PettingZoo ``ParallelEnv`` for any name in ``map_names()``; ``env_args`` as the
    trainer's ``[env_args]`` table (``state="smax"``, ``football_reward="scoring_checkpoints"``)."""
    return ParallelApsEnv(map_name, seed=seed, render_mode=render_mode, **env_args)
