"""The imagination's numbers at a run's last logged update (metrics.jsonl): return, value, scale, entropy."""
import json, sys
for run in sys.argv[1:]:
    rows = [json.loads(l) for l in open(f"{run}/metrics.jsonl")]
    d = [r for r in rows if "behavior/return" in r][-1]
    print(run, d["step"], {k.split("/")[1]: round(d[k], 3) for k in ("behavior/return", "behavior/value", "behavior/return_scale", "behavior/entropy", "train/updates")})
