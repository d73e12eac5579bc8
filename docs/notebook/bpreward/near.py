"""Where button-press's reward comes from, per episode: the TCP's distance to the button's point
(obs[4:7]) and the two terms of Meta-World's reward, for the scripted expert, the expert stopped short,
and learned greedy policies (reward terms recomputed from Meta-World's own compute_reward), as CSV.

    python near.py [LABEL=SPEC ...] > near-terms.csv    # SPEC: a `compenv eval --agent` spec,
                                                        # e.g. LABEL=wm3c:RUN_FOLDER
"""

import sys

import numpy as np

import compenv
from compenv.eval.adapters import as_agent
from compenv.reference import ExpertAgent


class StopShort(ExpertAgent):
    def act(self, obs, info=None):
        a = super().act(obs, info)
        s = info["state"]
        if abs(s[-2] - s[5]) < 0.06:
            a[:3] = 0.0
        return a


def run(agent, seed, label):
    env = compenv.make("button-press", obs_mode="state", privileged=True)
    raw = env.unwrapped._raw
    agent.reset(compenv.get_task("button-press"))
    obs, info = env.reset(seed=seed)
    total, succ, done, d, near_sum, press_sum, steps = 0.0, False, False, [], 0.0, 0.0, 0
    while not done:
        obs, r, term, trunc, info = env.step(agent.act(obs, info))
        rew, tcp_to_obj, tcp_open, ott, near, pressed = raw.compute_reward(None, raw._get_obs())
        press = 8 * pressed if tcp_to_obj <= 0.05 else 0.0
        d.append(tcp_to_obj)
        press_sum += press
        near_sum += rew - press
        total += r
        succ |= bool(info["success"])
        done = term or trunc
        steps += 1
    env.close()
    return total, succ, min(d), int(np.sum(np.array(d) <= 0.05)), near_sum, press_sum, steps


agents = [("expert", ExpertAgent()), ("expert-stopped-short", StopShort())]
for arg in sys.argv[1:]:
    label, _, spec = arg.partition("=")
    agents.append((label, as_agent(spec)))
# near_term / press_term: the two terms at the last simulator step of each agent step, summed over
# the episode (the env's reward sums both simulator steps of an action, so the return is about twice)
print("policy,reset_seed,return,success,closest_tcp_m,steps_within_5cm,steps,near_term,press_term")
for label, ag in agents:
    for s in range(5):
        t, ok, dmin, n, ns, ps, steps = run(ag, s, label)
        print(f"{label},{s},{t:.1f},{int(ok)},{dmin:.3f},{n},{steps},{ns:.1f},{ps:.1f}")
