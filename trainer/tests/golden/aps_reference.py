#!/usr/bin/env python3
"""Independent PyTorch reference for APS's teacher and auxiliary losses.

Writes `aps_reference.json`: fixed small parameters and inputs, and the intention matrix e,
the coordination embedding z, the intention l, L_info (both KL directions) and L_contra that the
Rust implementation must reproduce (shared/specs/aps-method.md, "Teacher path" and "Losses").

Layout of the JSON:
  config:  n_agents, obs_dim, hidden_dim (d_h), embed_dim (d_e), batch, time
  params:  PyTorch layout, Linear weights [out, in], biases [out];
           input_encoder (f_xi), intention_encoder (f_phi), hidden_encoder (f_zeta),
           w_q, w_k, w_v (plain matrices [d_e, d_e] used as x @ W, no bias),
           identity_encoder_1, identity_encoder_2 (f_psi = Linear(n, d_e), ReLU, Linear(d_e, d_e))
  inputs:  obs [B, T, n, d_o], hidden [B, T, n, d_h], filled [B, T] (0/1)
  outputs: e [B, T, n, n], z [B, T, n, d_e], l [B, T, n, d_e],
           loss_info (KL(P_l || P_z)), loss_info_teacher_student (KL(P_z || P_l)), loss_contra,
           grad_norm_info: per-parameter L2 norm of d loss_info / d param

Run: python3 trainer/tests/golden/aps_reference.py   (torch ≥ 2.0; CPU)
"""
import json
import math
import os

import torch

torch.manual_seed(20261213)
torch.set_default_dtype(torch.float64)

N, D_O, D_H, D_E, B, T = 3, 5, 4, 4, 2, 3


def linear(d_in, d_out):
    layer = torch.nn.Linear(d_in, d_out)
    return layer


f_xi = linear(D_O, D_E)
f_phi = linear(D_E, D_E)
f_zeta = linear(D_H, D_E)
w_q = torch.nn.Parameter(torch.randn(D_E, D_E) * 0.5)
w_k = torch.nn.Parameter(torch.randn(D_E, D_E) * 0.5)
w_v = torch.nn.Parameter(torch.randn(D_E, D_E) * 0.5)
psi_1 = linear(N, D_E)
psi_2 = linear(D_E, D_E)

obs = torch.randn(B, T, N, D_O)
hidden = torch.tanh(torch.randn(B, T, N, D_H))
filled = torch.tensor([[1.0, 1.0, 1.0], [1.0, 1.0, 0.0]])  # the last step of episode 1 is padding


def forward():
    obs_enc = f_xi(obs)                                   # [B, T, n, d_e]
    l = f_phi(torch.relu(obs_enc))                        # [B, T, n, d_e]
    h_bar = f_zeta(hidden.detach())                       # [B, T, n, d_e]
    q = h_bar @ w_q                                       # [B, T, n, d_e]
    k = h_bar @ w_k
    v = obs_enc @ w_v
    scores = q @ k.transpose(-1, -2) / math.sqrt(D_E)     # [B, T, n, n]
    eye = torch.eye(N, dtype=torch.bool)
    scores = scores.masked_fill(eye, float("-inf"))
    e = torch.softmax(scores, dim=-1)                     # rows sum to 1, e_ii = 0
    z = e @ v                                             # [B, T, n, d_e]
    log_p_l = torch.log_softmax(l, dim=-1)
    log_p_z = torch.log_softmax(z, dim=-1)
    kl_st = (log_p_l.exp() * (log_p_l - log_p_z)).sum(-1)  # [B, T, n]  KL(P_l || P_z)
    kl_ts = (log_p_z.exp() * (log_p_z - log_p_l)).sum(-1)  # [B, T, n]  KL(P_z || P_l)
    mask = filled.unsqueeze(-1).expand(B, T, N)
    loss_info = (kl_st * mask).sum() / mask.sum()
    loss_info_ts = (kl_ts * mask).sum() / mask.sum()
    c = psi_2(torch.relu(psi_1(e)))                       # [B, T, n, d_e]
    sim = c @ c.transpose(-1, -2)                         # [B, T, n, n]
    ce = -torch.log_softmax(sim, dim=-1).diagonal(dim1=-2, dim2=-1)  # [B, T, n]
    loss_contra = (ce * mask).sum() / mask.sum()
    return e, z, l, loss_info, loss_info_ts, loss_contra


e, z, l, loss_info, loss_info_ts, loss_contra = forward()
named = {
    "input_encoder.weight": f_xi.weight, "input_encoder.bias": f_xi.bias,
    "intention_encoder.weight": f_phi.weight, "intention_encoder.bias": f_phi.bias,
    "hidden_encoder.weight": f_zeta.weight, "hidden_encoder.bias": f_zeta.bias,
    "w_q": w_q, "w_k": w_k, "w_v": w_v,
    "identity_encoder_1.weight": psi_1.weight, "identity_encoder_1.bias": psi_1.bias,
    "identity_encoder_2.weight": psi_2.weight, "identity_encoder_2.bias": psi_2.bias,
}
grads = torch.autograd.grad(loss_info, list(named.values()), allow_unused=True)
grad_norm_info = {
    name: (0.0 if g is None else float(g.norm())) for name, g in zip(named, grads)
}


def tolist(x):
    return x.detach().tolist()


out = {
    "config": {"n_agents": N, "obs_dim": D_O, "hidden_dim": D_H, "embed_dim": D_E,
               "batch": B, "time": T},
    "params": {name: tolist(p) for name, p in named.items()},
    "inputs": {"obs": tolist(obs), "hidden": tolist(hidden), "filled": tolist(filled)},
    "outputs": {
        "e": tolist(e), "z": tolist(z), "l": tolist(l),
        "loss_info": loss_info.item(), "loss_info_teacher_student": loss_info_ts.item(),
        "loss_contra": loss_contra.item(), "grad_norm_info": grad_norm_info,
    },
}
path = os.path.join(os.path.dirname(os.path.abspath(__file__)), "aps_reference.json")
with open(path, "w") as f:
    json.dump(out, f, indent=1)
print(f"wrote {path}: loss_info={loss_info.item():.6f} loss_contra={loss_contra.item():.6f}")
