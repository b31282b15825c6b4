#!/usr/bin/env python3
"""Multiply-adds of one learner update at `trainer bench`'s shapes (B 32, T 60, n 5, obs 80,
12 actions, state 120, GRU 64, mixer embed 32 / hypernet 64, APS d_e 64): QMIX's and APS's
extra, counted from the products the fast path runs (docs/results.md, session 22)."""
B, T, n, d_o, A, S, H, E, Hy, d_e = 32, 60, 5, 80, 12, 120, 64, 32, 64, 64
d_in = d_o + A + n                      # obs, last action, agent id
R1 = (T + 1) * B * n                     # agent rows of the unroll
R = T * B                                # mixer rows
Ra = T * B * n                           # the teacher's rows (decision steps)
agent_fwd = R1 * (d_in * H + H * 3 * H + H * 3 * H + H * A)   # fc1, W_ih, W_hh, fc2
mixer_fwd = R * (S * (2 * Hy + 2 * E) + Hy * n * E + Hy * E + E)
online_bwd = (R1 * d_in * H                    # fc1: dW only
              + 2 * R1 * H * 3 * H * 2         # W_ih, W_hh: dW and dx
              + 2 * R1 * H * A                 # fc2 (dense count; the fast path needs less)
              + 2 * mixer_fwd)
qmix = 2 * (agent_fwd + mixer_fwd) + online_bwd
enc_fwd = R1 * (d_o * d_e + d_e * d_e + d_e * H)   # W_xi, W_phi, fc1's rows for l
enc_bwd = R1 * (d_o * d_e + 2 * d_e * d_e + 2 * d_e * H)
aux = 8 * Ra * H * d_e + 3 * Ra * n * d_e          # teacher h G, dG; L_info 3; L_contra 3 (+ K = n ones)
aps_extra = 2 * enc_fwd + enc_bwd + aux
print(f"QMIX update: {qmix / 1e6:.0f} M multiply-adds")
print(f"APS extra:   {aps_extra / 1e6:.0f} M (encoder fwd online+target {2 * enc_fwd / 1e6:.0f}, "
      f"encoder bwd {enc_bwd / 1e6:.0f}, teacher + aux losses {aux / 1e6:.0f})")
print(f"APS / QMIX arithmetic: {(qmix + aps_extra) / qmix:.2f}")
