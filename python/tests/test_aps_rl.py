"""The aps_rl package: PettingZoo conformance, VectorEnv against single envs, the runtime's
policies against the trainer's recording, and clear errors on bad input."""

import json
from pathlib import Path

import numpy as np
import pytest
from pettingzoo.test import parallel_api_test

import aps_rl

REPO = Path(__file__).resolve().parents[2]
FIRMWARE_DATA = REPO / "firmware" / "data"


@pytest.mark.parametrize("map_name", ["3m", "2s3z", "MMM2", "corridor", "academy_3_vs_1_with_keeper"])
def test_parallel_api(map_name):
    parallel_api_test(aps_rl.parallel_env(map_name, seed=1), num_cycles=200)


def test_every_map_builds_and_unknown_maps_are_named():
    names = aps_rl.map_names()
    assert {"3m", "2s3z", "two_step", "academy_3_vs_1_with_keeper"} <= set(names)
    for name in names:
        env = aps_rl.parallel_env(name)
        obs, infos = env.reset(seed=0)
        assert set(obs) == set(env.possible_agents) == set(infos)
    with pytest.raises(ValueError, match="no_such_map"):
        aps_rl.parallel_env("no_such_map")
    with pytest.raises(ValueError, match="env_args"):
        aps_rl.parallel_env("3m", colour="red")
    smax, smac = aps_rl.parallel_env("3m", state="smax"), aps_rl.parallel_env("3m")
    smax.reset(seed=0)
    smac.reset(seed=0)
    assert np.abs(smax.state()).max() > 1.0 >= np.abs(smac.state()).max()  # raw vs bounded


def random_joint(rng, masks):
    """One available action per agent, drawn from `rng`."""
    return np.array([rng.choice(np.flatnonzero(m)) for m in masks], dtype=np.int64)


def test_a_seeded_episode_repeats_and_masks_are_respected():
    def play(seed):
        env = aps_rl.parallel_env("2s3z")
        obs, infos = env.reset(seed=seed)
        rng = np.random.default_rng(7)
        trace = []
        while env.agents:
            acts = {a: int(rng.choice(np.flatnonzero(infos[a]["action_mask"]))) for a in env.agents}
            obs, rew, term, trunc, infos = env.step(acts)
            trace.append((sorted(acts.items()), next(iter(rew.values()))))
        return trace, env.state().copy()
    a, b = play(3), play(3)
    assert a[0] == b[0] and np.array_equal(a[1], b[1])
    assert play(4)[0] != a[0]
    env = aps_rl.parallel_env("3m")
    _, infos = env.reset(seed=0)
    bad = {a: int(np.flatnonzero(infos[a]["action_mask"] == 0)[0]) for a in env.agents}
    with pytest.raises(ValueError):
        env.step(bad)


def test_vector_env_equals_single_envs_with_the_same_seeds():
    num_envs, seed, steps = 4, 11, 400
    venv = aps_rl.VectorEnv("2s3z", num_envs, seed)
    singles = [aps_rl.Env("2s3z") for _ in range(num_envs)]
    episodes = [0] * num_envs
    for e, env in enumerate(singles):
        env.reset(aps_rl.episode_seed(seed, e, 0))
    obs, state, avail = venv.reset()
    assert obs.shape == (num_envs, venv.n_agents, venv.obs_dim)
    assert state.shape == (num_envs, venv.state_dim) and avail.dtype == bool
    rng = np.random.default_rng(0)
    ends = 0
    for _ in range(steps):
        for e, env in enumerate(singles):
            assert np.array_equal(obs[e], env.obs())
            assert np.array_equal(state[e], env.state())
            assert np.array_equal(avail[e], env.avail())
        actions = np.stack([random_joint(rng, avail[e]) for e in range(num_envs)])
        obs, state, avail, rewards, terminated, truncated, won = venv.step(actions)
        for e, env in enumerate(singles):
            r, term, trunc, info = env.step([int(a) for a in actions[e]])
            assert (r, term, trunc, info["battle_won"]) == (
                rewards[e], terminated[e], truncated[e], won[e])
            if term or trunc:
                ends += 1
                episodes[e] += 1
                env.reset(aps_rl.episode_seed(seed, e, episodes[e]))
    assert ends >= num_envs, "the comparison must cross auto-resets"
    with pytest.raises(ValueError, match="shape"):
        venv.step(np.zeros((num_envs + 1, venv.n_agents), dtype=np.int64))


def recording():
    return [json.loads(line) for line in (FIRMWARE_DATA / "recording.jsonl").read_text().splitlines()]


def test_policy_reproduces_the_trainers_recording():
    lines = recording()
    policy = aps_rl.Policy.load(FIRMWARE_DATA / "weights.bin")
    assert policy.numeric_kind == "f32"
    assert (policy.obs_dim, policy.n_actions) == (len(lines[0]["obs"]), len(lines[0]["avail"]))
    policy.reset()
    for line in lines:
        obs = np.asarray(line["obs"], dtype=np.float32)
        mask = np.asarray(line["avail"], dtype=bool)
        action, q = policy.act_q(obs, mask, line["agent"])
        assert action == line["action"], line
        assert np.max(np.abs(q - np.asarray(line["q"], dtype=np.float32))) < 1e-5


def test_every_f32_kernel_choice_reproduces_the_recording():
    lines = recording()
    policies = {k: aps_rl.Policy.load(FIRMWARE_DATA / "weights.bin", kernels=k)
                for k in ("columns", "lanes", "reference")}
    assert aps_rl.Policy.load(FIRMWARE_DATA / "weights.bin").kernels == "columns"
    assert {k: p.kernels for k, p in policies.items()} == {k: k for k in policies}
    assert aps_rl.Policy.load(FIRMWARE_DATA / "weights_int8.bin").kernels is None
    assert policies["columns"].vector_unit in ("avx512", "avx2", "baseline")
    assert policies["lanes"].vector_unit is None
    for line in lines:
        obs = np.asarray(line["obs"], dtype=np.float32)
        mask = np.asarray(line["avail"], dtype=bool)
        qs = {k: p.act_q(obs, mask, line["agent"]) for k, p in policies.items()}
        assert {a for a, _ in qs.values()} == {line["action"]}
        assert np.max(np.abs(qs["columns"][1] - qs["reference"][1])) < 1e-5
    with pytest.raises(ValueError, match="kernels"):
        aps_rl.Policy.load(FIRMWARE_DATA / "weights.bin", kernels="fast")


def test_act_batch_equals_one_act_per_agent_and_int8_agrees():
    lines = recording()
    n = 1 + max(line["agent"] for line in lines)
    single = aps_rl.Policy.load(FIRMWARE_DATA / "weights.bin")
    batched = aps_rl.Policy.load(FIRMWARE_DATA / "weights.bin")
    int8 = aps_rl.Policy.load(FIRMWARE_DATA / "weights_int8.bin")
    assert int8.numeric_kind == "int8"
    assert aps_rl.Policy.load(FIRMWARE_DATA / "weights_int8_compact.bin").numeric_kind == "int8_compact"
    assert aps_rl.Policy.load(FIRMWARE_DATA / "weights_int8_interleaved.bin").numeric_kind == "int8_interleaved"
    agree = total = 0
    for t in range(0, len(lines), n):
        step = lines[t:t + n]
        obs = np.asarray([l["obs"] for l in step], dtype=np.float32)
        masks = np.asarray([l["avail"] for l in step], dtype=bool)
        ids = np.asarray([l["agent"] for l in step], dtype=np.int64)
        got = batched.act_batch(obs, masks, ids)
        want = [single.act(obs[i], masks[i], int(ids[i])) for i in range(n)]
        assert list(got) == want
        for i in range(n):
            agree += int(int8.act(obs[i], masks[i], int(ids[i])) == want[i])
            total += 1
    assert agree / total >= 0.9, f"int8 agrees on {agree} of {total}"


def test_bad_policy_inputs_are_value_errors():
    with pytest.raises(ValueError):
        aps_rl.Policy(b"not a weights file")
    data = bytearray((FIRMWARE_DATA / "weights.bin").read_bytes())
    data[-1] ^= 0xFF  # the CRC no longer matches
    with pytest.raises(ValueError):
        aps_rl.Policy(bytes(data))
    with pytest.raises(OSError):
        aps_rl.Policy.load(FIRMWARE_DATA / "missing.bin")
    policy = aps_rl.Policy.load(FIRMWARE_DATA / "weights.bin")
    mask = np.ones(policy.n_actions, dtype=bool)
    with pytest.raises(ValueError):
        policy.act(np.zeros(policy.obs_dim + 1, dtype=np.float32), mask, 0)
    with pytest.raises(ValueError):
        policy.act(np.zeros(policy.obs_dim, dtype=np.float32), mask, policy.n_agents)
    with pytest.raises(ValueError):
        policy.act_batch(np.zeros((2, policy.obs_dim), dtype=np.float32),
                         np.ones((3, policy.n_actions), dtype=bool), np.zeros(2, dtype=np.int64))
