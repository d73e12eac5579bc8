"""Adam's step on the world model's, actor's and critic's parameters at `control` and `state`: the for-loop,
foreach and fused implementations; CPU ms per step, one thread:  python adam.py"""
from pathlib import Path
ROOT = Path(__file__).resolve().parents[3]
import sys, time, torch
sys.path.insert(0, str(ROOT / "benchmarks"))
from train_throughput import agent_loop
torch.set_num_threads(1)
for preset in ("control", "state"):
    loop, _ = agent_loop(preset, "state", {}, "cpu")
    loop.update()
    mods = {"model": [p for p in loop.model.parameters() if p.requires_grad], "actor": list(loop.behavior.actor.parameters()), "critic": list(loop.behavior.critic.parameters())}
    for name, ps in mods.items():
        for p in ps: p.grad = torch.randn_like(p)
        res = {}
        for kind in ("loop", "foreach", "fused"):
            kw = {"foreach": False} if kind == "loop" else ({"foreach": True} if kind == "foreach" else {"fused": True})
            opt = torch.optim.Adam(ps, lr=1e-4, eps=1e-8, **kw)
            opt.step()
            t = time.process_time()
            for _ in range(20): opt.step()
            res[kind] = (time.process_time() - t) / 20 * 1e3
        print(preset, name, len(ps), "tensors", sum(p.numel() for p in ps), "params", {k: round(v, 2) for k, v in res.items()}, "ms/step")
