"""The compiled update's ops by self CPU time (torch.profiler, 3 updates, one thread):  python ops.py control"""
from pathlib import Path
ROOT = Path(__file__).resolve().parents[3]
import sys, time, torch
sys.path.insert(0, str(ROOT / "benchmarks")); sys.path.insert(0, str(ROOT))
from train_throughput import agent_loop
from agents.wm3c.compiled import setup_compile
from torch.profiler import ProfilerActivity, profile
torch.set_num_threads(1)
preset = sys.argv[1]
loop, _ = agent_loop(preset, "state", {}, "cpu")
setup_compile("on", "cpu", [loop.model, loop.behavior])
for _ in range(2): loop.update()
ts=[]
for _ in range(5):
    s=time.process_time(); loop.update(); ts.append(time.process_time()-s)
print("median", sorted(ts)[2])
with profile(activities=[ProfilerActivity.CPU]) as prof:
    for _ in range(3): loop.update()
print(prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=45))
