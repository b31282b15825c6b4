#!/usr/bin/env python3
"""The QMIX update of `trainer bench`, in PyTorch (CPU), for the burn / PyTorch ratio.

Same shapes, layers and steps as trainer/src/bench.rs + learners/q_learner.rs:
B=32 episodes, T=60 steps, n=5 agents, obs 80, 12 actions, state 120, GRU 64, mixer embed 32,
hypernet 64; agent input = obs + last-action one-hot + agent-id one-hot (97). One update =
build inputs from the batch arrays -> online unroll (T+1 steps, grad) -> target unroll (no grad)
-> double-Q -> target mixer -> TD(lambda) targets (lambda 0.6, gamma 0.99, time limits
bootstrap) -> masked MSE -> backward -> clip_grad_norm_(10) -> Adam(lr 1e-3).
Acting: one batched forward for 8 envs x 5 agents + masked epsilon-greedy selection.

    python3 bench/torch_qmix_update.py --threads 2 --iters 20
"""
import argparse
import json
import statistics
import time

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

B, T, N, OBS, A, S, H, E, HYP, ENVS = 32, 60, 5, 80, 12, 120, 64, 32, 64, 8
D_IN = OBS + A + N


class RNNAgent(nn.Module):
    def __init__(self):
        super().__init__()
        self.fc1 = nn.Linear(D_IN, H)
        self.rnn = nn.GRUCell(H, H)
        self.fc2 = nn.Linear(H, A)

    def step_hidden(self, x, h):
        return self.rnn(F.relu(self.fc1(x)), h)


class QMixer(nn.Module):
    def __init__(self):
        super().__init__()
        self.hyper_w1 = nn.Sequential(nn.Linear(S, HYP), nn.ReLU(), nn.Linear(HYP, N * E))
        self.hyper_b1 = nn.Linear(S, E)
        self.hyper_wf = nn.Sequential(nn.Linear(S, HYP), nn.ReLU(), nn.Linear(HYP, E))
        self.v = nn.Sequential(nn.Linear(S, E), nn.ReLU(), nn.Linear(E, 1))

    def forward(self, qs, states):  # [R, n], [R, S] -> [R]
        r = qs.shape[0]
        w1 = self.hyper_w1(states).abs().view(r, N, E)
        b1 = self.hyper_b1(states).view(r, 1, E)
        hidden = F.elu(torch.bmm(qs.view(r, 1, N), w1) + b1)
        wf = self.hyper_wf(states).abs().view(r, E, 1)
        return (torch.bmm(hidden, wf).view(r, 1) + self.v(states)).view(r)


class QplexMixer(nn.Module):
    """QPLEX's duplex dueling mixer as pymarl2's qplex.yaml configures the authors' DMAQer
    (weighted_head, is_minus_one, stop-gradient advantage, 2-layer extractors)."""

    dueling = True

    def __init__(self, heads=4, adv=64):
        super().__init__()
        mlp = lambda d_in, d_out, width: nn.Sequential(nn.Linear(d_in, width), nn.ReLU(), nn.Linear(width, d_out))
        self.hyper_w = mlp(S, N, HYP)
        self.v = mlp(S, N, HYP)
        self.key = nn.ModuleList([mlp(S, 1, adv) for _ in range(heads)])
        self.agents = nn.ModuleList([mlp(S, N, adv) for _ in range(heads)])
        self.action = nn.ModuleList([mlp(S + N * A, N, adv) for _ in range(heads)])

    def forward(self, qs, states, max_q, onehot):  # [R, n], [R, S], [R, n], [R, n*A] -> [R]
        w = self.hyper_w(states).abs() + 1e-10
        v = self.v(states)
        q = w * qs + v
        adv = (q - (w * max_q + v)).detach()
        data = torch.cat([states, onehot], dim=1)
        lam = torch.stack([(k(states).abs() + 1e-10) * torch.sigmoid(g(states)) * torch.sigmoid(c(data))
                           for k, g, c in zip(self.key, self.agents, self.action)], dim=1).sum(1)
        return q.sum(1) + (adv * (lam - 1.0)).sum(1)


def synthetic_batch(rng):
    avail = rng.random((B, T + 1, N, A)) < 0.5
    avail[..., 0] = True
    actions = np.zeros((B, T, N), dtype=np.int64)
    for b in range(B):
        for t in range(T):
            for i in range(N):
                ok = np.flatnonzero(avail[b, t, i])
                actions[b, t, i] = ok[rng.integers(len(ok))]
    terminated = np.zeros((B, T), dtype=np.float32)
    terminated[::2, T - 1] = 1.0
    return dict(
        obs=rng.random((B, T + 1, N, OBS), dtype=np.float32),
        state=rng.random((B, T + 1, S), dtype=np.float32),
        avail=avail,
        actions=actions,
        reward=rng.random((B, T), dtype=np.float32),
        terminated=terminated,
        filled=np.ones((B, T), dtype=np.float32),
    )


def td_lambda_targets(reward, terminated, mask, next_q, gamma, lam):
    """[B, T] each; next_q[:, t] = target value of the state after step t. G_L = Q_L."""
    out = torch.zeros_like(reward)
    g_next = next_q[:, -1]  # full-length episodes; one cut short is terminated, so its padding adds 0
    for t in range(reward.shape[1] - 1, -1, -1):
        g = reward[:, t] + gamma * (1 - terminated[:, t]) * ((1 - lam) * next_q[:, t] + lam * g_next)
        out[:, t] = g * mask[:, t]
        g_next = g
    return out


def update(agent, mixer, t_agent, t_mixer, optim, params, batch):
    # Inputs [T+1, B*n, d_in] from the batch arrays (counted, as in Rust).
    obs = torch.from_numpy(batch["obs"])  # [B, T+1, n, obs]
    actions = torch.from_numpy(batch["actions"])  # [B, T, n]
    last = torch.zeros(B, T + 1, N, A)
    last[:, 1:] = F.one_hot(actions, A).float()
    ids = torch.eye(N).expand(B, T + 1, N, N)
    inputs = torch.cat([obs, last, ids], dim=-1).transpose(0, 1).reshape(T + 1, B * N, D_IN)
    avail = torch.from_numpy(batch["avail"]).transpose(0, 1)  # [T+1, B, n, A]
    states = torch.from_numpy(batch["state"]).transpose(0, 1)  # [T+1, B, S]
    acts = actions.transpose(0, 1).unsqueeze(-1)  # [T, B, n, 1]
    reward = torch.from_numpy(batch["reward"])
    term = torch.from_numpy(batch["terminated"])
    mask_bt = torch.from_numpy(batch["filled"])

    h = torch.zeros(B * N, H)
    hs = []
    for t in range(T + 1):
        h = agent.step_hidden(inputs[t], h)
        hs.append(h)
    q_all = agent.fc2(torch.stack(hs)).view(T + 1, B, N, A)
    chosen = q_all[:T].gather(3, acts).view(T * B, N)
    dueling = getattr(mixer, "dueling", False)
    if dueling:  # QPLEX: max over the available actions (no grad) and the taken joint action
        q_now = q_all.detach()[:T]
        greedy = q_now.masked_fill(~avail[:T], -1e7).argmax(3, keepdim=True)
        max_now = q_now.gather(3, greedy).view(T * B, N)
        onehot_now = F.one_hot(acts.squeeze(-1), A).float().view(T * B, N * A)
        q_tot = mixer(chosen, states[:T].reshape(T * B, S), max_now, onehot_now)
    else:
        q_tot = mixer(chosen, states[:T].reshape(T * B, S))  # [T*B]

    with torch.no_grad():
        y_all = F.relu(t_agent.fc1(inputs.reshape((T + 1) * B * N, D_IN)))
        h = torch.zeros(B * N, H)
        hs = []
        for t in range(T + 1):
            h = t_agent.rnn(y_all[t * B * N:(t + 1) * B * N], h)
            hs.append(h)
        tq_all = t_agent.fc2(torch.stack(hs)).view(T + 1, B, N, A)
        q_det = q_all.detach()[1:].masked_fill(~avail[1:], -1e7)
        best = q_det.argmax(3, keepdim=True)
        tq_best = tq_all[1:].gather(3, best).view(T * B, N)
        if dueling:  # the target's own max, at the online greedy joint action
            tgreedy = tq_all[1:].masked_fill(~avail[1:], -1e7).argmax(3, keepdim=True)
            tmax = tq_all[1:].gather(3, tgreedy).view(T * B, N)
            onehot_next = F.one_hot(best.squeeze(-1), A).float().view(T * B, N * A)
            next_tot = t_mixer(tq_best, states[1:].reshape(T * B, S), tmax, onehot_next)
        else:
            next_tot = t_mixer(tq_best, states[1:].reshape(T * B, S))
        next_tot = next_tot.view(T, B).t()  # [B, T]
        targets = td_lambda_targets(reward, term, mask_bt, next_tot, 0.99, 0.6).t().reshape(T * B)
    mask = mask_bt.t().reshape(T * B)
    td = (q_tot - targets) * mask
    loss = (td ** 2).sum() / mask.sum()
    optim.zero_grad()
    loss.backward()
    grad_norm = torch.nn.utils.clip_grad_norm_(params, 10.0)
    optim.step()
    return loss.item(), float(grad_norm)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--iters", type=int, default=20)
    ap.add_argument("--warmup", type=int, default=3)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    rng = np.random.default_rng(1)
    agent, mixer = RNNAgent(), QMixer()
    t_agent, t_mixer = RNNAgent(), QMixer()
    t_agent.load_state_dict(agent.state_dict())
    t_mixer.load_state_dict(mixer.state_dict())
    params = list(agent.parameters()) + list(mixer.parameters())
    optim = torch.optim.Adam(params, lr=1e-3)
    batch = synthetic_batch(rng)
    times = []
    for i in range(args.warmup + args.iters):
        t0 = time.perf_counter()
        loss, _ = update(agent, mixer, t_agent, t_mixer, optim, params, batch)
        ms = (time.perf_counter() - t0) * 1e3
        assert np.isfinite(loss)
        if i >= args.warmup:
            times.append(ms)

    rows = ENVS * N
    x_np = rng.random((rows, D_IN), dtype=np.float32)
    avail = torch.ones(rows, A, dtype=torch.bool)
    h = torch.zeros(rows, H)
    act = []
    with torch.no_grad():
        for i in range(550):
            t0 = time.perf_counter()
            x = torch.from_numpy(x_np)
            h = agent.step_hidden(x, h)
            q = agent.fc2(h).masked_fill(~avail, -float("inf"))
            greedy = q.argmax(1)
            rand = torch.multinomial(avail.float(), 1).squeeze(1)
            pick = torch.rand(rows) < 0.05
            actions = torch.where(pick, rand, greedy).numpy()
            if i >= 50:
                act.append((time.perf_counter() - t0) * 1e6)
            del actions
    print(json.dumps({
        "torch": torch.__version__,
        "threads": args.threads,
        "update_ms_median": statistics.median(times),
        "update_ms_min": min(times),
        "act_us_median": statistics.median(act),
    }, indent=2))


if __name__ == "__main__":
    main()
