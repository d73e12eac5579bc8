"""The world model's filtering loop unrolled into one compiled graph (`unroll`) or not (`steps`): the first
update's wall time (the compilation) and the median CPU s of 8 updates:  python unroll.py control unroll|steps"""
from pathlib import Path
ROOT = Path(__file__).resolve().parents[3]
import sys, time, torch
sys.path[:0] = [str(ROOT), str(ROOT / "benchmarks")]
from train_throughput import agent_loop
from agents.wm3c.compiled import setup_compile, compiled
from agents.wm3c.world_model import WorldModel, State
torch.set_num_threads(1)
preset = sys.argv[1]; unroll = sys.argv[2] == "unroll"
def observe_all(self, state, prev_action, is_first, embed_proj, ctx, sample):
    posts, priors = [], []
    for t in range(prev_action.shape[1]):
        state, prior = WorldModel.observe_step(self, state, prev_action[:, t], is_first[:, t], embed_proj[:, t], ctx, sample)
        posts.append(state); priors.append(prior)
    return State.stack(posts), State.stack(priors)
if unroll:
    def observe(self, obs, prev_action, is_first, token_ids, *, state=None, sample=True, embed=None):
        b = prev_action.shape[0]
        embed_proj = self.post_embed(self.embed(obs) if embed is None else embed)
        ctx = self.context(token_ids, b)
        state = state if state is not None else self.initial(b)
        fn = compiled(observe_all, self.compiled)
        return fn(self, state, prev_action, is_first.float(), embed_proj, ctx, sample)
    WorldModel.observe = observe
loop, _ = agent_loop(preset, "state", {}, "cpu")
setup_compile("on", "cpu", [loop.model, loop.behavior])
t0 = time.time(); loop.update(); print("first update (compile)", round(time.time() - t0, 1), "s wall", flush=True)
loop.update()
ts = []
for _ in range(8):
    s = time.process_time(); loop.update(); ts.append(time.process_time() - s)
print(preset, sys.argv[2], "median CPU s", round(sorted(ts)[4], 4))
