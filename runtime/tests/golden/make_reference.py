#!/usr/bin/env python3
"""Reference Q-values and hidden states from PyTorch for `tests/reference.rs`.

Regenerate (CPU PyTorch and numpy from PyPI):

    pip install torch numpy
    python3 runtime/tests/golden/make_reference.py > runtime/tests/golden/reference.json

The weights are not stored: they are regenerated bit-for-bit from the same SplitMix64 stream as
`runtime::testing::random_tensors` (uniform +-1/sqrt(fan_in), computed in float32), and the JSON
records a CRC-32 of them so the Rust test proves both sides hold the same weights. The network
is built from real `torch.nn.Linear` and `torch.nn.GRUCell` modules, loaded with those weights,
and run step by step over a recorded input sequence with the greedy action fed back as the next
step's last action.
"""

import json
import sys
import zlib

import numpy as np
import torch
from torch import nn

MASK64 = (1 << 64) - 1


class SplitMix64:
    def __init__(self, seed):
        self.state = seed & MASK64

    def next_u64(self):
        self.state = (self.state + 0x9E3779B97F4A7C15) & MASK64
        z = self.state
        z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & MASK64
        z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & MASK64
        return z ^ (z >> 31)

    def next_signed_unit(self):
        u = np.float32(self.next_u64() >> 40) / np.float32(1 << 24)
        return np.float32(2.0) * u - np.float32(1.0)


def tensor_table(spec):
    """(name, rows, cols) in the runtime's table order (runtime/src/format.rs)."""
    d_o, n_a, n_ag, d_h, d_e = (spec[k] for k in ("obs_dim", "n_actions", "n_agents", "d_h", "d_e"))
    d_x = d_o + (n_a if spec["last_action"] else 0) + (n_ag if spec["agent_id"] else 0)
    d_x += d_e if spec["intention_encoder"] else 0
    table = []
    if spec["intention_encoder"]:
        table += [("enc_w", d_e, d_o), ("enc_b", d_e, 1), ("int_w", d_e, d_e), ("int_b", d_e, 1)]
    table += [
        ("fc1_w", d_h, d_x), ("fc1_b", d_h, 1),
        ("ih_w", 3 * d_h, d_h), ("ih_b", 3 * d_h, 1),
        ("hh_w", 3 * d_h, d_h), ("hh_b", 3 * d_h, 1),
        ("fc2_w", n_a, d_h), ("fc2_b", n_a, 1),
    ]
    return table


def random_tensors(spec, seed):
    rng = SplitMix64(seed)
    out, fan_in = {}, 1
    for name, rows, cols in tensor_table(spec):
        if name.endswith("_w"):
            fan_in = max(cols, 1)
        bound = np.float32(1.0) / np.sqrt(np.float32(fan_in))
        vals = np.array([bound * rng.next_signed_unit() for _ in range(rows * cols)], dtype=np.float32)
        out[name] = vals.reshape(rows, cols) if cols > 1 or name.endswith("_w") else vals
    return out


def load(linear, w, b):
    with torch.no_grad():
        linear.weight.copy_(torch.from_numpy(np.asarray(w, dtype=np.float32).reshape(linear.weight.shape)))
        linear.bias.copy_(torch.from_numpy(np.asarray(b, dtype=np.float32)))


def build(spec, t):
    d_o, n_a, d_h, d_e = spec["obs_dim"], spec["n_actions"], spec["d_h"], spec["d_e"]
    net = {}
    if spec["intention_encoder"]:
        net["enc"] = nn.Linear(d_o, d_e)
        load(net["enc"], t["enc_w"], t["enc_b"])
        net["int"] = nn.Linear(d_e, d_e)
        load(net["int"], t["int_w"], t["int_b"])
    net["fc1"] = nn.Linear(t["fc1_w"].shape[1], d_h)
    load(net["fc1"], t["fc1_w"], t["fc1_b"])
    net["gru"] = nn.GRUCell(d_h, d_h)
    with torch.no_grad():
        net["gru"].weight_ih.copy_(torch.from_numpy(t["ih_w"]))
        net["gru"].bias_ih.copy_(torch.from_numpy(t["ih_b"]))
        net["gru"].weight_hh.copy_(torch.from_numpy(t["hh_w"]))
        net["gru"].bias_hh.copy_(torch.from_numpy(t["hh_b"]))
    net["fc2"] = nn.Linear(d_h, n_a)
    load(net["fc2"], t["fc2_w"], t["fc2_b"])
    return net


def onehot(i, n):
    v = torch.zeros(n)
    if i is not None:
        v[i] = 1.0
    return v


def case(name, spec, seed, steps, input_seed):
    t = random_tensors(spec, seed)
    crc = 0
    for tname, _, _ in tensor_table(spec):
        crc = zlib.crc32(np.ascontiguousarray(t[tname], dtype="<f4").tobytes(), crc)
    net = build(spec, t)
    n_a, n_ag, d_h = spec["n_actions"], spec["n_agents"], spec["d_h"]
    gen = torch.Generator().manual_seed(input_seed)
    h = [torch.zeros(d_h) for _ in range(n_ag)]
    last = [None] * n_ag
    records = []
    with torch.no_grad():
        for step in range(steps):
            for i in range(n_ag):
                obs = torch.randn(spec["obs_dim"], generator=gen) * 1.5
                avail = torch.rand(n_a, generator=gen) < 0.7
                avail[int(torch.randint(n_a, (1,), generator=gen))] = True
                parts = [obs]
                if spec["last_action"]:
                    parts.append(onehot(last[i], n_a))
                if spec["agent_id"]:
                    parts.append(onehot(i, n_ag))
                if spec["intention_encoder"]:
                    parts.append(net["int"](torch.relu(net["enc"](obs))))
                y = torch.relu(net["fc1"](torch.cat(parts)))
                h_new = net["gru"](y[None], h[i][None])[0]
                q = net["fc2"](h_new)
                action = int(torch.argmax(q.masked_fill(~avail, float("-inf"))))
                records.append({
                    "step": step, "agent": i,
                    "obs": [float(v) for v in obs],
                    "avail": [bool(v) for v in avail],
                    "last_action": last[i],
                    "q": [float(v) for v in q],
                    "h": [float(v) for v in h_new],
                    "action": action,
                })
                h[i], last[i] = h_new, action
    return {"name": name, "spec": spec, "seed": seed, "weights_crc32": crc, "records": records}


def spec(obs, actions, agents, d_h, d_e, last_action, agent_id, encoder):
    return {"obs_dim": obs, "n_actions": actions, "n_agents": agents, "d_h": d_h, "d_e": d_e,
            "last_action": last_action, "agent_id": agent_id, "intention_encoder": encoder}


def main():
    torch.set_num_threads(1)
    cases = [
        case("all_features", spec(6, 5, 3, 8, 4, True, True, True), seed=1, steps=6, input_seed=11),
        case("no_features", spec(5, 4, 2, 6, 0, False, False, False), seed=2, steps=6, input_seed=12),
        case("ids_no_encoder", spec(7, 3, 4, 5, 0, True, True, False), seed=3, steps=4, input_seed=13),
        case("3m_like", spec(30, 9, 3, 64, 64, True, True, True), seed=4, steps=5, input_seed=14),
    ]
    json.dump({"torch": torch.__version__, "cases": cases}, sys.stdout, indent=None)
    sys.stdout.write("\n")


if __name__ == "__main__":
    main()
