#!/usr/bin/env python3
"""Redoes the trainer's QMIX (or QPLEX) updates in PyTorch on identical inputs and compares.

    trainer bench --dump-update dump.json [--algo qplex]
    python3 bench/torch_update_parity.py dump.json [--tol 2e-4]

The dump holds the initial networks (online = target), a synthetic batch and, after each of
three updates, the trainer's loss_td, pre-clip gradient norm and networks. This script loads the
same parameters into the PyTorch update of bench/torch_qmix_update.py (double-Q, TD(lambda),
masked MSE, clip_grad_norm_, Adam) and prints the largest relative differences as JSON; exit 1
when one exceeds --tol (default 2e-4). The parameter difference is counted in units of lr: Adam
normalises every gradient component, so a component 1e-4 of the largest carries its rounding
error into a whole step; the batch has padded episodes (which the trainer skips and PyTorch
masks, summing the gradients in another order), and three QPLEX updates differ by 1.0e-4 lr
(1e-7 on parameters of 0.29, 3.5 ulp) where the loss agrees to 2e-7.
"""
import argparse
import json
import os
import sys

import numpy as np
import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import torch_qmix_update as q  # noqa: E402


def load_linear(linear, p):
    linear.weight.data = torch.tensor(p["weight"], dtype=torch.float32).view_as(linear.weight)
    linear.bias.data = torch.tensor(p["bias"], dtype=torch.float32).view_as(linear.bias)


def load_mlp(seq, p):
    load_linear(seq[0], p["l0"])
    load_linear(seq[2], p["l1"])


def load_qplex(mixer, p):
    load_mlp(mixer.hyper_w, p["hyper_w"])
    load_mlp(mixer.v, p["v"])
    for k, head in enumerate(p["heads"]):
        load_mlp(mixer.key[k], head["key"])
        load_mlp(mixer.agents[k], head["agents"])
        load_mlp(mixer.action[k], head["action"])


def load_networks(agent, mixer, nets):
    load_linear(agent.fc1, nets["fc1"])
    load_linear(agent.fc2, nets["fc2"])
    agent.rnn.weight_ih.data = torch.tensor(nets["rnn_ih"]["weight"]).view_as(agent.rnn.weight_ih)
    agent.rnn.bias_ih.data = torch.tensor(nets["rnn_ih"]["bias"]).view_as(agent.rnn.bias_ih)
    agent.rnn.weight_hh.data = torch.tensor(nets["rnn_hh"]["weight"]).view_as(agent.rnn.weight_hh)
    agent.rnn.bias_hh.data = torch.tensor(nets["rnn_hh"]["bias"]).view_as(agent.rnn.bias_hh)
    if "qplex" in nets:
        load_qplex(mixer, nets["qplex"])
        return
    for name, layer in [("hyper_w1_0", mixer.hyper_w1[0]), ("hyper_w1_1", mixer.hyper_w1[2]),
                        ("hyper_b1", mixer.hyper_b1), ("hyper_wf_0", mixer.hyper_wf[0]),
                        ("hyper_wf_1", mixer.hyper_wf[2]), ("v_0", mixer.v[0]), ("v_1", mixer.v[2])]:
        load_linear(layer, nets[name])


def flat(agent, mixer):
    return torch.cat([p.detach().flatten() for p in list(agent.parameters()) + list(mixer.parameters())])


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("dump")
    ap.add_argument("--tol", type=float, default=2e-4)
    a = ap.parse_args()
    d = json.load(open(a.dump))
    s = d["shapes"]
    q.B, q.T, q.N, q.OBS, q.A, q.S = s["batch"], s["steps"], s["n_agents"], s["obs_dim"], s["n_actions"], s["state_dim"]
    q.H, q.E, q.HYP = d["hidden"], d["embed"], d["hypernet"]
    q.D_IN = q.OBS + q.A + q.N
    torch.set_num_threads(1)
    b = d["batch"]
    B, T1, N, A = q.B, q.T + 1, q.N, q.A
    batch = dict(
        obs=np.asarray(b["obs"], dtype=np.float32).reshape(B, T1, N, q.OBS),
        state=np.asarray(b["state"], dtype=np.float32).reshape(B, T1, q.S),
        avail=np.asarray(b["avail"], dtype=bool).reshape(B, T1, N, A),
        actions=np.asarray(b["actions"], dtype=np.int64).reshape(B, q.T, N),
        reward=np.asarray(b["reward"], dtype=np.float32).reshape(B, q.T),
        terminated=np.asarray(b["terminated"], dtype=np.float32).reshape(B, q.T),
        filled=np.asarray(b["filled"], dtype=np.float32).reshape(B, q.T),
    )
    if d.get("mixer", "qmix") == "qplex":
        make_mixer = lambda: q.QplexMixer(d["qplex"]["heads"], d["qplex"]["adv_hypernet_embed"])
    else:
        make_mixer = q.QMixer
    agent, mixer, t_agent, t_mixer = q.RNNAgent(), make_mixer(), q.RNNAgent(), make_mixer()
    load_networks(agent, mixer, d["initial"])
    load_networks(t_agent, t_mixer, d["initial"])
    params = list(agent.parameters()) + list(mixer.parameters())
    lr, eps = d["learner"]["lr"], d["learner"]["eps"]
    optim = torch.optim.Adam(params, lr=lr, eps=eps)
    rows = []
    worst = 0.0
    for k, u in enumerate(d["updates"]):
        loss, grad_norm = q.update(agent, mixer, t_agent, t_mixer, optim, params, batch)
        ref_a, ref_m = q.RNNAgent(), make_mixer()
        load_networks(ref_a, ref_m, u["networks"])
        mine, theirs = flat(agent, mixer), flat(ref_a, ref_m)
        dp = float((mine - theirs).abs().max())
        rel = lambda x, y: abs(x - y) / max(abs(y), 1e-12)
        row = {"update": k, "loss_td": [u["loss_td"], loss], "grad_norm": [u["grad_norm"], grad_norm],
               "rel_loss": rel(u["loss_td"], loss), "rel_grad_norm": rel(u["grad_norm"], grad_norm),
               "max_abs_param_diff": dp, "max_abs_param": float(theirs.abs().max())}
        worst = max(worst, row["rel_loss"], row["rel_grad_norm"], dp / lr)
        rows.append(row)
    report = {"torch": torch.__version__, "mixer": d.get("mixer", "qmix"), "updates": rows,
              "worst (relative loss / grad norm, param diff in units of lr)": worst, "tol": a.tol}
    print(json.dumps(report, indent=1))
    sys.exit(0 if worst <= a.tol else 1)


if __name__ == "__main__":
    main()
