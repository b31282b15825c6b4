#!/usr/bin/env python3
"""Checks an exported agent.onnx with the independent ONNX toolchain.

  onnx_check.py --onnx agent.onnx --record rec.jsonl
      onnx.checker, then replays the recording's observations through onnxruntime (one hidden
      state per agent, reset at t = 0) and compares the Q-values with the recorded ones.
      Prints JSON; exits 1 if max |dQ| > --tol or any greedy action differs.
  onnx_check.py --onnx agent.onnx --synthesize out.jsonl [--episodes E --steps T --seed S]
      onnx.checker, then runs onnxruntime closed-loop on random observations and masks and
      writes a recording of its own decisions, for `export verify` to replay through the Rust
      runtime (the two must agree within 1e-5).
  onnx_check.py --onnx agent.onnx --record rec.jsonl --latency 50
      also times onnxruntime per step (one agent's decision per session.run, one intra-op
      thread, as a robot would call it): median and fastest pass in ns per decision.

Needs: pip install onnx onnxruntime numpy
"""
import argparse
import json
import sys

import numpy as np
import onnx
import onnxruntime as ort


def load(path):
    model = onnx.load(path)
    onnx.checker.check_model(model, full_check=True)
    sess = ort.InferenceSession(path, providers=["CPUExecutionProvider"])
    shapes = {i.name: i.shape for i in sess.get_inputs()}
    return sess, shapes["obs"][1], shapes["h"][1], sess.get_outputs()[0].shape[1]


def step(sess, obs, last, agent, h):
    q, h_new = sess.run(None, {
        "obs": np.asarray(obs, dtype=np.float32).reshape(1, -1),
        "last_action": np.asarray([-1 if last is None else last], dtype=np.int64),
        "agent_id": np.asarray([agent], dtype=np.int64),
        "h": h,
    })
    return q[0], h_new


def greedy(q, avail):
    masked = np.where(np.asarray(avail, dtype=bool), q, -np.inf)
    return int(np.argmax(masked))


def replay(sess, d_h, path, tol):
    hidden, max_dq, sum_dq, count, agree, lines = {}, 0.0, 0.0, 0, 0, 0
    with open(path) as f:
        for raw in f:
            if not raw.strip():
                continue
            r = json.loads(raw)
            key = r["agent"]
            if r["t"] == 0 or key not in hidden:
                hidden[key] = np.zeros((1, d_h), dtype=np.float32)
            q, hidden[key] = step(sess, r["obs"], r["last_action"], r["agent"], hidden[key])
            dq = np.abs(q - np.asarray(r["q"], dtype=np.float32))
            max_dq = max(max_dq, float(dq.max()))
            sum_dq += float(dq.sum())
            count += dq.size
            agree += int(greedy(q, r["avail"]) == r["action"])
            lines += 1
    report = {"decisions": lines, "action_agreement": agree / max(lines, 1),
              "max_abs_dq": max_dq, "mean_abs_dq": sum_dq / max(count, 1), "tol": tol}
    print(json.dumps(report))
    return max_dq <= tol and agree == lines


def latency(onnx_path, path, d_h, repeats):
    """ns per decision of session.run over the recording's decisions, one thread."""
    import time
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 1
    opts.inter_op_num_threads = 1
    sess = ort.InferenceSession(onnx_path, sess_options=opts, providers=["CPUExecutionProvider"])
    rows = [json.loads(r) for r in open(path) if r.strip()]
    feeds = [(r["agent"], r["t"] == 0, {
        "obs": np.asarray(r["obs"], dtype=np.float32).reshape(1, -1),
        "last_action": np.asarray([-1 if r["last_action"] is None else r["last_action"]], dtype=np.int64),
        "agent_id": np.asarray([r["agent"]], dtype=np.int64)}) for r in rows]
    def one_pass():
        hidden = {}
        start = time.perf_counter_ns()
        for agent, first, feed in feeds:
            if first or agent not in hidden:
                hidden[agent] = np.zeros((1, d_h), dtype=np.float32)
            feed["h"] = hidden[agent]
            _, hidden[agent] = sess.run(None, feed)
        return (time.perf_counter_ns() - start) / max(len(feeds), 1)
    one_pass()
    times = sorted(one_pass() for _ in range(max(repeats, 1)))
    return {"onnxruntime": ort.__version__, "decisions": len(feeds), "repeats": repeats,
            "ns_per_decision_median": times[len(times) // 2], "ns_per_decision_min": times[0]}


def synthesize(sess, d_o, d_h, n_actions, n_agents, out, episodes, steps, seed):
    rng = np.random.default_rng(seed)
    with open(out, "w") as f:
        for episode in range(episodes):
            hidden = [np.zeros((1, d_h), dtype=np.float32) for _ in range(n_agents)]
            last = [None] * n_agents
            for t in range(steps):
                for agent in range(n_agents):
                    obs = rng.uniform(-1, 1, d_o).astype(np.float32)
                    avail = rng.random(n_actions) > 0.3
                    avail[0] = True
                    q, hidden[agent] = step(sess, obs, last[agent], agent, hidden[agent])
                    action = greedy(q, avail)
                    f.write(json.dumps({
                        "episode": episode, "t": t, "agent": agent,
                        "obs": [float(x) for x in obs], "avail": [bool(x) for x in avail],
                        "last_action": last[agent], "q": [float(x) for x in q],
                        "action": action}) + "\n")
                    last[agent] = action
    print(json.dumps({"synthesized": out, "episodes": episodes, "steps": steps,
                      "agents": n_agents}))
    return True


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--onnx", required=True)
    p.add_argument("--record")
    p.add_argument("--synthesize")
    p.add_argument("--agents", type=int, help="number of agents (synthesize; default: from the model doc)")
    p.add_argument("--episodes", type=int, default=3)
    p.add_argument("--steps", type=int, default=20)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--tol", type=float, default=1e-5)
    p.add_argument("--latency", type=int, metavar="REPEATS", help="with --record: also time onnxruntime")
    a = p.parse_args()
    sess, d_o, d_h, n_actions = load(a.onnx)
    if a.record:
        ok = replay(sess, d_h, a.record, a.tol)
        if a.latency:
            print(json.dumps({"latency": latency(a.onnx, a.record, d_h, a.latency)}))
    elif a.synthesize:
        n_agents = a.agents
        if n_agents is None:
            doc = onnx.load(a.onnx).doc_string
            n_agents = int(doc.split("agents ")[1].split(",")[0])
        ok = synthesize(sess, d_o, d_h, n_actions, n_agents, a.synthesize, a.episodes, a.steps, a.seed)
    else:
        p.error("give --record or --synthesize")
    sys.exit(0 if ok else 1)


if __name__ == "__main__":
    main()
