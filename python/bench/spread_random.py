"""The uniform random policy's return on mpe2's simple_spread_v4 (the bar the training test
must clear): 200 episodes seeded 0..199, actions from numpy's default_rng(0).

    python3 python/bench/spread_random.py
"""

import json

import numpy as np
from mpe2 import simple_spread_v4


def main():
    env = simple_spread_v4.parallel_env(max_cycles=25)
    rng = np.random.default_rng(0)
    returns = []
    for episode in range(200):
        env.reset(seed=episode)
        total = 0.0
        while env.agents:
            _, rewards, _, _, _ = env.step({a: int(rng.integers(5)) for a in env.agents})
            total += sum(rewards.values())
        returns.append(total)
    r = np.array(returns)
    print(json.dumps({"episodes": len(r), "return_mean": round(float(r.mean()), 2),
                      "return_std": round(float(r.std()), 2),
                      "se_of_64_episode_mean": round(float(r.std() / np.sqrt(64)), 2)}))


if __name__ == "__main__":
    main()
