"""Three full-agent updates from seed 0 (train_throughput.py --agent's loop) at `control` (REINFORCE, dynamics,
the replay critic) and `state`, by the code of ROOT; saves the actor's and critic's parameters and the metrics to OUT
for comparing two commits:  python equiv.py ROOT OUT"""
import sys, torch, json
root = sys.argv[1]; sys.path.insert(0, root + "/benchmarks"); sys.path.insert(0, root)
from train_throughput import agent_loop
torch.set_num_threads(1)
out = {}
for name, extra in [("control", {}), ("dyn", {"actor_grad": "dynamics"}), ("replay", {"imag_starts": 0, "critic_replay": 0.3}), ("state", {})]:
    preset = "state" if name == "state" else "control"
    loop, _ = agent_loop(preset, "state", extra, "cpu")
    ms = [loop.update() for _ in range(3)]
    params = {k: v.detach().clone() for k, v in list(loop.behavior.actor.state_dict().items()) + [("c." + k, v) for k, v in loop.behavior.critic.state_dict().items()]}
    torch.save({"params": params, "metrics": ms}, f"{sys.argv[2]}/{name}.pt")
    print(name, {k: round(v, 5) for k, v in ms[-1].items() if k.startswith("behavior/")})
