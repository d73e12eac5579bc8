"""The two-hot loss and mean, eager, forward and backward: the dense encoding against the two bins' logits
(logsumexp or log-softmax); CPU ms per call, one thread:  python hl.py"""
from pathlib import Path
ROOT = Path(__file__).resolve().parents[3]
import time, torch, sys
sys.path.insert(0, str(ROOT))
from agents.wm3c.networks import TwoHotHead, symexp, symlog
torch.set_num_threads(1)
head = TwoHotHead(8, 8, 1)
def dense(logits, t): return -(head.two_hot(t) * logits.log_softmax(-1)).sum(-1)
def neighbours(t):
    x = symlog(t).clamp(head.bins[0], head.bins[-1])
    below = (torch.searchsorted(head.bins, x.contiguous(), right=True) - 1).clamp(0, len(head.bins) - 2)
    lo, hi = head.bins[below], head.bins[below + 1]
    return below, ((x - lo) / (hi - lo)).clamp(0, 1)
def gath(logits, t):
    below, w = neighbours(t); pair = logits.gather(-1, torch.stack([below, below + 1], -1))
    return torch.logsumexp(logits, -1) - ((1 - w) * pair[..., 0] + w * pair[..., 1])
def lsm_gath(logits, t):
    below, w = neighbours(t); lp = logits.log_softmax(-1)
    pair = lp.gather(-1, torch.stack([below, below + 1], -1))
    return -((1 - w) * pair[..., 0] + w * pair[..., 1])
for n in (512, 3840, 16*512):
    logits = torch.randn(n, 255, requires_grad=True); t = torch.randn(n) * 10
    for name, f in (("dense", dense), ("lse+gather", gath), ("logsoftmax+gather", lsm_gath)):
        for _ in range(3): f(logits, t).mean().backward()
        s = time.process_time()
        for _ in range(50): f(logits, t).mean().backward()
        print(n, name, round((time.process_time() - s) / 50 * 1e3, 3), "ms fwd+bwd")
    for name, f in (("mean mul-sum", lambda l: symexp((l.softmax(-1) * head.bins).sum(-1))), ("mean matmul", lambda l: symexp(l.softmax(-1) @ head.bins))):
        s = time.process_time()
        for _ in range(50): f(logits).mean().backward()
        print(n, name, round((time.process_time() - s) / 50 * 1e3, 3), "ms fwd+bwd")
