#!/usr/bin/env python3
"""Redoes the trainer's MAPPO / IPPO updates in PyTorch on identical inputs and compares.

    trainer bench --dump-update dump.json --algo mappo      (or --algo ippo)
    trainer bench --dump-update dump.json --algo mappo --set ppo_chunk_length=3   (chunked BPTT)
    python3 bench/torch_ppo_parity.py dump.json [--tol 1e-5]

The dump holds the initial actor and critic, a synthetic rollout (one episode cut by the time
limit, one terminated early, padding), and after each of two updates (3 epochs x 2 minibatches,
the trainer's episode order recorded) the trainer's statistics and networks. This script is an
independent PyTorch implementation of the same update: recurrent actor and critic (nn.GRUCell,
whole-episode unroll, or chunks of ppo_chunk_length steps started from the no-grad rollout
pass's hidden states), GAE with time-limit bootstrap, MAPPO's ValueNorm, standardised
advantages, clipped surrogate with entropy bonus, clipped Huber value loss,
clip_grad_norm_ per network, one Adam. It prints the largest differences (relative for losses and norms, absolute for
parameters and for the near-zero surrogate, KL and clip fraction) as JSON and
exits 1 when one exceeds --tol.
"""
import argparse
import json
import os
import sys

import numpy as np
import torch
import torch.nn as nn

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from torch_update_parity import load_linear  # noqa: E402


class RnnAgent(nn.Module):
    def __init__(self, d_in, hidden, d_out):
        super().__init__()
        self.fc1 = nn.Linear(d_in, hidden)
        self.rnn = nn.GRUCell(hidden, hidden)
        self.fc2 = nn.Linear(hidden, d_out)

    def unroll(self, x, h0=None, hidden=False):
        """x: [S, R, d] -> outputs [S, R, d_out] (and the hidden states [S, R, H]), from h0
        [R, H] (zeros by default)."""
        h = torch.zeros(x.shape[1], self.rnn.hidden_size) if h0 is None else h0
        out, hs = [], []
        for step in range(x.shape[0]):
            h = self.rnn(torch.relu(self.fc1(x[step])), h)
            out.append(self.fc2(h))
            hs.append(h)
        return (torch.stack(out), torch.stack(hs)) if hidden else torch.stack(out)


def gather_chunks(x, chunks, part, length, limit):
    """Rows of time-major x [T_, B, n, ...] for the chunks `part` (indices into `chunks`, each
    (episode, first step)): [length, k, n, ...], zeros where first + s >= limit."""
    out = torch.zeros((length, len(part)) + tuple(x.shape[2:]), dtype=x.dtype)
    for j, c in enumerate(part):
        e, first = chunks[c]
        for step in range(length):
            if first + step < limit:
                out[step, j] = x[first + step, e]
    return out


def load(agent, p):
    load_linear(agent.fc1, p["fc1"])
    load_linear(agent.fc2, p["fc2"])
    agent.rnn.weight_ih.data = torch.tensor(p["rnn_ih"]["weight"]).view_as(agent.rnn.weight_ih)
    agent.rnn.bias_ih.data = torch.tensor(p["rnn_ih"]["bias"]).view_as(agent.rnn.bias_ih)
    agent.rnn.weight_hh.data = torch.tensor(p["rnn_hh"]["weight"]).view_as(agent.rnn.weight_hh)
    agent.rnn.bias_hh.data = torch.tensor(p["rnn_hh"]["bias"]).view_as(agent.rnn.bias_hh)


def flat(agent):
    return np.concatenate([agent.fc1.weight.detach().numpy().ravel(), agent.fc1.bias.detach().numpy(),
                           agent.rnn.weight_ih.detach().numpy().ravel(), agent.rnn.bias_ih.detach().numpy(),
                           agent.rnn.weight_hh.detach().numpy().ravel(), agent.rnn.bias_hh.detach().numpy(),
                           agent.fc2.weight.detach().numpy().ravel(), agent.fc2.bias.detach().numpy()])


def flat_json(p):
    return np.concatenate([np.ravel(p[k][f]) for k in ["fc1", "rnn_ih", "rnn_hh", "fc2"]
                           for f in ["weight", "bias"]]).astype(np.float32)


class ValueNorm:
    """MAPPO's ValueNorm (beta 0.99999, debiased, variance floored at 1e-2), in float64."""

    def __init__(self, beta=0.99999):
        self.mean = self.mean_sq = self.debias = 0.0
        self.beta = beta

    def update(self, x):
        x = np.asarray(x, dtype=np.float64)
        w = self.beta
        self.mean = self.mean * w + x.mean() * (1 - w)
        self.mean_sq = self.mean_sq * w + (x * x).mean() * (1 - w)
        self.debias = self.debias * w + (1 - w)

    def mean_std(self):
        d = max(self.debias, 1e-5)
        m = self.mean / d
        var = max(self.mean_sq / d - m * m, 1e-2)
        return np.float32(m), np.float32(np.sqrt(var))


def huber(e, delta):
    return torch.where(e.abs() <= delta, 0.5 * e * e, delta * (e.abs() - 0.5 * delta))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("dump")
    ap.add_argument("--tol", type=float, default=1e-5)
    args = ap.parse_args()
    d = json.load(open(args.dump))
    torch.set_default_dtype(torch.float32)
    sh, cfg, bt = d["shapes"], d["ppo"], d["batch"]
    n, a, o, sd = sh["n_agents"], sh["n_actions"], sh["obs_dim"], sh["state_dim"]
    b, t = bt["b"], bt["t"]
    obs = torch.tensor(bt["obs"], dtype=torch.float32).view(b, t + 1, n, o)
    state = torch.tensor(bt["state"], dtype=torch.float32).view(b, t + 1, sd)
    avail = torch.tensor(bt["avail"]).view(b, t + 1, n, a)
    actions = torch.tensor(bt["actions"], dtype=torch.int64).view(b, t, n)
    reward = np.array(bt["reward"], dtype=np.float32).reshape(b, t)
    terminated = np.array(bt["terminated"]).reshape(b, t)
    filled = torch.tensor(bt["filled"], dtype=torch.float32).view(b, t)
    lens = bt["lens"]

    # Inputs [T+1, B, n, d]: actor [o, onehot(a_prev), onehot(i)]; MAPPO's critic [s, onehot(i)].
    eye = torch.eye(n).expand(t + 1, b, n, n)
    prev = torch.zeros(t + 1, b, n, a)
    prev[1:] = nn.functional.one_hot(actions.permute(1, 0, 2), a).float()
    actor_x = torch.cat([obs.permute(1, 0, 2, 3), prev, eye], -1)
    if d["critic_input"] == "GlobalState":
        critic_x = torch.cat([state.permute(1, 0, 2).unsqueeze(2).expand(t + 1, b, n, sd), eye], -1)
    else:
        critic_x = actor_x
    unavail = ~avail.permute(1, 0, 2, 3)[:t]  # [T, B, n, A]
    act_tm = actions.permute(1, 0, 2)  # [T, B, n]
    mask = filled.t().unsqueeze(-1).expand(t, b, n)  # [T, B, n]

    hidden = d["hidden"]
    actor = RnnAgent(actor_x.shape[-1], hidden, a)
    critic = RnnAgent(critic_x.shape[-1], hidden, 1)
    load(actor, d["initial"]["actor"])
    load(critic, d["initial"]["critic"])
    params = list(actor.parameters()) + list(critic.parameters())
    opt = torch.optim.Adam(params, lr=cfg["lr"], eps=cfg["optim_eps"])
    vnorm = ValueNorm()
    clip, gamma, lam = cfg["clip"], cfg["gamma"], cfg["gae_lambda"]

    def log_probs(x, eps_idx):
        logits = actor.unroll(x[:, eps_idx].reshape(t + 1, -1, x.shape[-1]))[:t]
        logits = logits.reshape(t, len(eps_idx), n, a)
        return torch.log_softmax(logits.masked_fill(unavail[:, eps_idx], -1e10), -1)

    worst = {}

    def compare(name, ours, theirs, absolute=False):
        ours, theirs = np.asarray(ours, dtype=np.float64), np.asarray(theirs, dtype=np.float64)
        scale = 1.0 if absolute else np.maximum(np.abs(theirs), 1e-3)
        diff = np.max(np.abs(ours - theirs) / scale)
        worst[name] = max(worst.get(name, 0.0), float(diff))

    all_eps = list(range(b))
    chunk_len, chunks = cfg.get("chunk_length", 0), [tuple(c) for c in d.get("chunks", [])]
    for upd in d["updates"]:
        with torch.no_grad():
            old_logp = log_probs(actor_x, all_eps).gather(-1, act_tm.unsqueeze(-1)).squeeze(-1)
            v_raw, hc = critic.unroll(critic_x.reshape(t + 1, b * n, -1), hidden=True)
            v_raw = v_raw.reshape(t + 1, b, n)
            _, ha = actor.unroll(actor_x.reshape(t + 1, b * n, -1), hidden=True)
            ha, hc = ha.reshape(t + 1, b, n, hidden), hc.reshape(t + 1, b, n, hidden)
        if cfg["value_norm"]:
            m, s = vnorm.mean_std()
            values = v_raw.numpy() * s + m
        else:
            values = v_raw.numpy()
        adv = np.zeros((t, b, n), dtype=np.float32)
        for e in range(b):
            nxt = np.zeros(n, dtype=np.float32)
            for step in reversed(range(lens[e])):
                term = terminated[e, step]
                last = step + 1 == lens[e]
                next_v = np.zeros(n, dtype=np.float32) if term else values[step + 1, e]
                if term or last:
                    nxt = np.zeros(n, dtype=np.float32)
                delta = reward[e, step] + np.float32(gamma) * next_v - values[step, e]
                nxt = (delta + np.float32(gamma) * np.float32(lam) * nxt).astype(np.float32)
                adv[step, e] = nxt
        returns = adv + values[:t]
        mnp = mask.numpy() > 0
        compare("advantage_mean", upd["advantage_mean"], adv[mnp].mean())
        compare("value_mean", upd["value_mean"], values[:t][mnp].mean())
        compare("return_mean", upd["return_mean"], returns[mnp].mean())
        if cfg["value_norm"]:
            vnorm.update(returns[mnp])
            m, s = vnorm.mean_std()
            targets = torch.tensor((returns - m) / s, dtype=torch.float32)
            old_values = v_raw[:t]
        else:
            targets = torch.tensor(returns)
            old_values = torch.tensor(values[:t])
        mean = adv[mnp].mean()
        std = np.sqrt(((adv[mnp] - mean) ** 2).mean())
        adv_n = torch.tensor(np.where(mnp, (adv - mean) / (std + 1e-5), 0.0), dtype=torch.float32)

        sums = {k: 0.0 for k in ["pg_loss", "critic_loss", "entropy", "approx_kl", "clip_fraction",
                                 "actor_grad_norm", "critic_grad_norm"]}
        passes = 0
        def h0_of(h_all, part):
            """Each chunk's initial state [k·n, H]: the rollout's after step first − 1."""
            rows = [torch.zeros(n, hidden) if chunks[c][1] == 0 else h_all[chunks[c][1] - 1, chunks[c][0]]
                    for c in part]
            return torch.cat(rows, 0)

        for epoch in upd["plan"]:
            for part in epoch:
                if chunk_len > 0:
                    L = chunk_len
                    g = lambda x, limit=t: gather_chunks(x, chunks, part, L, limit)  # noqa: E731
                    mk, act_p, old_p, A = g(mask), g(act_tm), g(old_logp), g(adv_n)
                    xa, xc = g(actor_x, t + 1), g(critic_x, t + 1)
                    logits = actor.unroll(xa.reshape(L, -1, xa.shape[-1]), h0_of(ha, part))
                    logits = logits.reshape(L, len(part), n, a).masked_fill(g(unavail), -1e10)
                    logp_all = torch.log_softmax(logits, -1)
                    v = critic.unroll(xc.reshape(L, -1, xc.shape[-1]), h0_of(hc, part)).reshape(L, len(part), n)
                    ov, tg = g(old_values), g(targets)
                else:
                    mk, act_p, old_p, A = mask[:, part], act_tm[:, part], old_logp[:, part], adv_n[:, part]
                    logp_all = log_probs(actor_x, part)
                    v = critic.unroll(critic_x[:, part].reshape(t + 1, len(part) * n, -1))[:t]
                    v = v.reshape(t, len(part), n)
                    ov, tg = old_values[:, part], targets[:, part]
                msum = max(float(mk.sum()), 1.0)
                logp = logp_all.gather(-1, act_p.unsqueeze(-1)).squeeze(-1)
                ent = -(logp_all.exp() * logp_all).sum(-1)
                log_ratio = logp - old_p
                ratio = log_ratio.exp()
                surr = torch.min(ratio * A, ratio.clamp(1 - clip, 1 + clip) * A)
                pg = -(surr * mk).sum() / msum
                ent_mean = (ent * mk).sum() / msum
                actor_loss = pg - cfg["entropy_coef"] * ent_mean
                opt.zero_grad()
                actor_loss.backward()
                agn = torch.nn.utils.clip_grad_norm_(list(actor.parameters()), cfg["grad_norm_clip"])
                vc = ov + (v - ov).clamp(-clip, clip)
                vl = torch.max(huber(tg - vc, cfg["huber_delta"]), huber(tg - v, cfg["huber_delta"]))
                vloss = (vl * mk).sum() / msum
                (vloss * cfg["value_loss_coef"]).backward()
                cgn = torch.nn.utils.clip_grad_norm_(list(critic.parameters()), cfg["grad_norm_clip"])
                opt.step()
                with torch.no_grad():
                    sums["pg_loss"] += float(pg)
                    sums["critic_loss"] += float(vloss)
                    sums["entropy"] += float(ent_mean)
                    sums["approx_kl"] += float((((ratio - 1) - log_ratio) * mk).sum() / msum)
                    sums["clip_fraction"] += float((((ratio - 1).abs() > clip).float() * mk).sum() / msum)
                    sums["actor_grad_norm"] += float(agn)
                    sums["critic_grad_norm"] += float(cgn)
                passes += 1
        for k, v in sums.items():
            # The surrogate (standardised advantages), KL and clip fraction sit near 0:
            # absolute differences; the rest relative.
            compare(k, upd[k], v / passes, absolute=k in ("pg_loss", "approx_kl", "clip_fraction"))
        # Parameters: the largest absolute difference, as bench/torch_update_parity.py.
        compare("actor_params", flat_json(upd["networks"]["actor"]), flat(actor), absolute=True)
        compare("critic_params", flat_json(upd["networks"]["critic"]), flat(critic), absolute=True)

    print(json.dumps({"critic_input": d["critic_input"], "chunk_length": chunk_len, "torch": torch.__version__,
                      "max_abs_param": float(max(np.abs(flat(actor)).max(), np.abs(flat(critic)).max())),
                      "max_diff": worst}, indent=1))
    bad = {k: v for k, v in worst.items() if v > args.tol}
    if bad:
        print(f"exceeds tol {args.tol}: {bad}", file=sys.stderr)
        sys.exit(1)


if __name__ == "__main__":
    main()
