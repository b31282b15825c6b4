"""Independent check of smax_rollout.py's first-done accounting: same rollouts, but
through JaxMARL's own auto-resetting env.step + SMAXLogWrapper (win = reward >= 1.0).
Different key stream, so compare statistically. Usage: python check_logwrapper.py MAP POLICY"""
import json, sys
import jax, jax.numpy as jnp
from jaxmarl.wrappers.baselines import SMAXLogWrapper
from smax_rollout import make_env, MAX_LEN
from jaxmarl.environments.smax.heuristic_enemy import create_heuristic_policy, get_heuristic_policy_initial_state

m, pol, N = sys.argv[1], sys.argv[2], 1024
base = make_env(m); env = SMAXLogWrapper(base)
agents = base.agents; na = base.num_allies
hp = create_heuristic_policy(base, 0)
def ep(key):
    key, rk = jax.random.split(key)
    obs, st = env.reset(rk)
    ps = jax.tree.map(lambda *x: jnp.stack(x), *([get_heuristic_policy_initial_state()] * na))
    def body(c, _):
        key, obs, st, ps, got, ret, ln, win = c
        key, ak, sk = jax.random.split(key, 3)
        keys = jax.random.split(ak, na)
        if pol == "random":
            av = base.get_avail_actions(st.env_state)
            acts = {a: jax.random.categorical(keys[i], jnp.where(av[a] > 0, 0.0, -jnp.inf)) for i, a in enumerate(agents)}
        elif pol == "stop":
            acts = {a: 4 for a in agents}
        else:
            arr, ps = jax.vmap(hp)(keys, ps, jnp.stack([obs[a] for a in agents]))
            acts = {a: arr[i] for i, a in enumerate(agents)}
        obs, st, r, d, info = env.step(sk, st, acts)
        first = (~got) & info["returned_episode"][0]
        ret = jnp.where(first, info["returned_episode_returns"][0], ret)
        ln = jnp.where(first, info["returned_episode_lengths"][0], ln)
        win = jnp.where(first, info["returned_won_episode"][0], win)
        return (key, obs, st, ps, got | first, ret, ln, win), None
    c, _ = jax.lax.scan(body, (key, obs, st, ps, False, 0.0, 0.0, 0.0), None, length=MAX_LEN)
    return c[4:]
got, ret, ln, win = jax.jit(jax.vmap(ep))(jax.random.split(jax.random.PRNGKey(1), N))
se = lambda x: float(jnp.std(x) / jnp.sqrt(N))
print(json.dumps(dict(map=m, policy=pol, all_done=bool(got.all()), win_rate=float(win.mean()), win_se=se(win),
      mean_return=float(ret.mean()), ret_se=se(ret), mean_len=float(ln.mean()), len_se=se(ln),
      max_len=float(ln.max()), frac_len_101=float((ln == 101).mean()))))
