/*
 * Loads a weights.bin (f32 or int8) through the C interface, replays a recorded episode
 * (firmware/data/episode.bin: f32 observations, or episode_int8.bin: Q3.12 observations) in a
 * closed loop, prints one line per decision and checks every action against the one the Rust
 * host recorded. Exit status: 0 when all match, 1 on a mismatch, 2 on an error.
 *
 * Output lines: "<step> <agent> <action> <q...>" with f32 Q-values as their 8 hex bit digits
 * or Q.12 integers, the same format as `cargo run -p aps-runtime-ffi --example expected`.
 * With f32 observations it then replays the episode again through aps_act_batch (all agents
 * of a step in one call) and checks that every action and Q-value bit equals the first pass,
 * and a third time on the column kernels (aps_policy_use_columns): the same actions, Q within
 * 1e-5.
 *
 *   gcc -std=c99 -Wall -Wextra -Werror -I runtime-ffi/include runtime-ffi/examples/c/main.c \
 *       target/release/libaps_runtime.a -lpthread -ldl -lm -o aps_demo
 *   ./aps_demo firmware/data/weights.bin firmware/data/episode.bin
 */
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "aps_runtime.h"

#define MAX_AGENTS 16
#define MAX_OBS 512
#define MAX_Q 256

static uint8_t *read_file(const char *path, size_t *len) {
    FILE *f = fopen(path, "rb");
    if (!f) return NULL;
    if (fseek(f, 0, SEEK_END) != 0) { fclose(f); return NULL; }
    long n = ftell(f);
    if (n < 0 || fseek(f, 0, SEEK_SET) != 0) { fclose(f); return NULL; }
    uint8_t *buf = malloc((size_t)n + 1);
    if (buf && fread(buf, 1, (size_t)n, f) != (size_t)n) { free(buf); buf = NULL; }
    fclose(f);
    *len = (size_t)n;
    return buf;
}

static uint32_t u32_le(const uint8_t *p) {
    return (uint32_t)p[0] | (uint32_t)p[1] << 8 | (uint32_t)p[2] << 16 | (uint32_t)p[3] << 24;
}

/* Replays an f32 episode (records of obs, mask, action after a 20-byte header) through
 * aps_act_batch, one call per step from fresh states; writes every action to
 * actions_out[t * agents + a] and Q-value to q_out[(t * agents + a) * n_actions + k]. */
static ApsStatus replay_batched(const ApsPolicy *policy, ApsAgentState *states, const uint8_t *ep,
                                uint32_t steps, uint32_t agents, uint32_t obs_dim,
                                uint32_t n_actions, size_t record, uint32_t *actions_out,
                                float *q_out) {
    static float obs[MAX_AGENTS * MAX_OBS], q[MAX_AGENTS * MAX_Q];
    static uint8_t avail[MAX_AGENTS * MAX_Q];
    uint32_t ids[MAX_AGENTS], actions[MAX_AGENTS];
    int32_t last[MAX_AGENTS];
    for (uint32_t a = 0; a < agents; a++) {
        aps_agent_state_reset(&states[a]);
        last[a] = -1;
        ids[a] = a;
    }
    const uint8_t *rec = ep + 20;
    for (uint32_t t = 0; t < steps; t++) {
        for (uint32_t a = 0; a < agents; a++, rec += record) {
            for (uint32_t k = 0; k < obs_dim; k++) {
                uint32_t bits = u32_le(rec + 4 * k);
                memcpy(&obs[a * obs_dim + k], &bits, 4);
            }
            memcpy(&avail[a * n_actions], rec + obs_dim * 4, n_actions);
        }
        size_t failed = 0;
        ApsStatus st = aps_act_batch(policy, states, agents, ids, obs, (size_t)agents * obs_dim,
                                     avail, (size_t)agents * n_actions, last, q,
                                     (size_t)agents * n_actions, actions, &failed);
        if (st != APS_STATUS_OK) {
            fprintf(stderr, "step %u: aps_act_batch: %s (agent %zu)\n", t, aps_status_str(st), failed);
            return st;
        }
        for (uint32_t a = 0; a < agents; a++) {
            actions_out[(size_t)t * agents + a] = actions[a];
            memcpy(&q_out[((size_t)t * agents + a) * n_actions], &q[a * n_actions],
                   n_actions * sizeof(float));
            last[a] = (int32_t)actions[a];
        }
    }
    return APS_STATUS_OK;
}

int main(int argc, char **argv) {
    if (argc != 3) {
        fprintf(stderr, "usage: %s WEIGHTS.bin EPISODE.bin\n", argv[0]);
        return 2;
    }
    size_t wlen = 0, elen = 0;
    uint8_t *weights = read_file(argv[1], &wlen);
    uint8_t *ep = read_file(argv[2], &elen);
    if (!weights || !ep) {
        fprintf(stderr, "cannot read %s or %s\n", argv[1], argv[2]);
        return 2;
    }

    /* Caller-owned storage: the policy borrows `weights`, which stays alive until exit. */
    ApsPolicy policy;
    ApsStatus st = aps_policy_load(weights, wlen, &policy);
    if (st != APS_STATUS_OK) {
        fprintf(stderr, "aps_policy_load: %s (%d)\n", aps_status_str(st), (int)st);
        return 2;
    }
    ApsPolicyInfo info;
    aps_policy_info(&policy, &info);

    if (elen < 20) { fprintf(stderr, "episode too short\n"); return 2; }
    int fixed = memcmp(ep, "APSQ", 4) == 0;
    if (!fixed && memcmp(ep, "APSE", 4) != 0) { fprintf(stderr, "bad episode magic\n"); return 2; }
    uint32_t steps = u32_le(ep + 4), agents = u32_le(ep + 8);
    uint32_t obs_dim = u32_le(ep + 12), n_actions = u32_le(ep + 16);
    if (agents > MAX_AGENTS || obs_dim > MAX_OBS || n_actions > MAX_Q ||
        obs_dim != info.obs_dim || n_actions != info.n_actions) {
        fprintf(stderr, "episode does not fit this model or this program's buffers\n");
        return 2;
    }
    size_t obs_bytes = fixed ? 2 : 4;
    size_t record = obs_dim * obs_bytes + n_actions + 1;
    if (elen < 20 + (size_t)steps * agents * record) { fprintf(stderr, "episode truncated\n"); return 2; }
    fprintf(stderr, "policy: kind %u, d_o %u, %u actions, %u agents, d_h %u, d_e %u; "
            "ApsPolicy %zu bytes, ApsAgentState %zu bytes\n",
            info.numeric_kind, info.obs_dim, info.n_actions, info.n_agents, info.d_h, info.d_e,
            aps_policy_storage_size(), aps_agent_state_size());

    ApsAgentState states[MAX_AGENTS];
    int32_t last[MAX_AGENTS];
    for (uint32_t a = 0; a < agents; a++) {
        st = aps_agent_state_init(&policy, &states[a]);
        if (st != APS_STATUS_OK) { fprintf(stderr, "state init: %s\n", aps_status_str(st)); return 2; }
        last[a] = -1;
    }

    unsigned mismatches = 0;
    /* The single-call pass's actions and Q bits, for the batched pass to compare with. */
    uint32_t *seen_actions = malloc((size_t)steps * agents * sizeof(uint32_t));
    uint32_t *seen_q = malloc((size_t)steps * agents * n_actions * sizeof(uint32_t));
    if (!seen_actions || !seen_q) { fprintf(stderr, "out of memory\n"); return 2; }
    const uint8_t *rec = ep + 20;
    for (uint32_t t = 0; t < steps; t++) {
        for (uint32_t a = 0; a < agents; a++, rec += record) {
            const uint8_t *avail = rec + obs_dim * obs_bytes;
            unsigned expected = rec[record - 1];
            uint32_t action = 0;
            printf("%u %u", t, a);
            if (fixed) {
                int16_t obs[MAX_OBS];
                int32_t q[MAX_Q];
                for (uint32_t k = 0; k < obs_dim; k++)
                    obs[k] = (int16_t)(uint16_t)(rec[2 * k] | rec[2 * k + 1] << 8);
                st = aps_act_fixed(&policy, &states[a], a, obs, obs_dim, avail, n_actions, last[a],
                                   q, n_actions, &action);
                printf(" %u", action);
                for (uint32_t k = 0; k < n_actions && st == APS_STATUS_OK; k++) printf(" %d", (int)q[k]);
            } else {
                float obs[MAX_OBS], q[MAX_Q];
                for (uint32_t k = 0; k < obs_dim; k++) {
                    uint32_t bits = u32_le(rec + 4 * k);
                    memcpy(&obs[k], &bits, 4);
                }
                st = aps_act(&policy, &states[a], a, obs, obs_dim, avail, n_actions, last[a], q,
                             n_actions, &action);
                printf(" %u", action);
                for (uint32_t k = 0; k < n_actions && st == APS_STATUS_OK; k++) {
                    uint32_t bits;
                    memcpy(&bits, &q[k], 4);
                    printf(" %08x", bits);
                    seen_q[((size_t)t * agents + a) * n_actions + k] = bits;
                }
            }
            printf("\n");
            if (st != APS_STATUS_OK) {
                fprintf(stderr, "step %u agent %u: %s\n", t, a, aps_status_str(st));
                return 2;
            }
            if (action != expected) mismatches++;
            seen_actions[(size_t)t * agents + a] = action;
            last[a] = (int32_t)action;
        }
    }

    /* The same episode through the batched call (one aps_act_batch per step): every action
     * and Q-value bit equal to the first pass; then once more on the column kernels (a
     * transposed copy of the weights in storage we own): the same actions, Q within 1e-5. */
    if (!fixed) {
        size_t n = (size_t)steps * agents;
        uint32_t *batch_actions = malloc(n * sizeof(uint32_t));
        float *batch_q = malloc(n * n_actions * sizeof(float));
        if (!batch_actions || !batch_q) { fprintf(stderr, "out of memory\n"); return 2; }
        for (int pass = 0; pass < 2; pass++) {
            float *storage = NULL;
            if (pass == 1) {
                size_t clen = 0;
                st = aps_policy_column_storage_len(&policy, &clen);
                storage = malloc(clen * sizeof(float));
                if (st != APS_STATUS_OK || !storage) { fprintf(stderr, "column storage: %s\n", aps_status_str(st)); return 2; }
                st = aps_policy_use_columns(&policy, storage, clen);
                if (st != APS_STATUS_OK) { fprintf(stderr, "aps_policy_use_columns: %s\n", aps_status_str(st)); return 2; }
            }
            st = replay_batched(&policy, states, ep, steps, agents, obs_dim, n_actions, record,
                                batch_actions, batch_q);
            if (st != APS_STATUS_OK) return 2;
            unsigned action_diffs = 0, bit_diffs = 0;
            float max_dq = 0.0f;
            for (size_t r = 0; r < n; r++) {
                if (batch_actions[r] != seen_actions[r]) action_diffs++;
                for (uint32_t k = 0; k < n_actions; k++) {
                    float first, got = batch_q[r * n_actions + k];
                    uint32_t bits = seen_q[r * n_actions + k], got_bits;
                    memcpy(&first, &bits, 4);
                    memcpy(&got_bits, &got, 4);
                    if (got_bits != bits) bit_diffs++;
                    float d = got > first ? got - first : first - got;
                    if (d > max_dq) max_dq = d;
                }
            }
            if (pass == 0) {
                fprintf(stderr, "aps_act_batch: %u steps of %u agents, %u differences from aps_act\n",
                        steps, agents, action_diffs + bit_diffs);
                if (action_diffs + bit_diffs) return 1;
            } else {
                fprintf(stderr, "column kernels: %u action differences from aps_act, max |dQ| %.2e\n",
                        action_diffs, (double)max_dq);
                if (action_diffs || max_dq > 1e-5f) return 1;
                free(storage);
            }
        }
        free(batch_actions);
        free(batch_q);
    }

    /* A refused call reports a status and leaves the state alone. */
    uint32_t action = 0;
    st = aps_act(&policy, &states[0], 0, NULL, 0, NULL, 0, -1, NULL, 0, &action);
    if (st != APS_STATUS_OBSERVATION_LENGTH && st != APS_STATUS_NUMERIC_KIND_MISMATCH) {
        fprintf(stderr, "expected a refusal, got %s\n", aps_status_str(st));
        return 2;
    }
    fprintf(stderr, "%u decisions, %u action mismatches against the recorded host actions\n",
            steps * agents, mismatches);
    free(seen_actions);
    free(seen_q);
    free(weights);
    free(ep);
    return mismatches ? 1 : 0;
}
