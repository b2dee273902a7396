"""The PyTorch peer of benchmarks/bench_train.cpp: one training step (forward in
training mode, weighted cross-entropy of every output as ssc's loss, backward,
SGD with momentum and weight decay) of the same architecture
(tools/pytorch/ssc_models.py), in PyTorch's best CPU configuration:
torch.set_num_threads(2), oneDNN (mkldnn) on, and GLIBC_TUNABLES=glibc.malloc.hugetlb=1
(the script re-executes itself with it when it is not set).

    /usr/bin/python3 benchmarks/peer/train_step_peer.py [--arch realtime] [--batch 2]
        [--steps 5] [--warmup 1] [--grid X,Y,Z] [--threads 2]

Prints one line of `key value` pairs like bench_train: median, min and max step time
of --steps timed steps after --warmup untimed ones.
"""
import argparse
import os
import statistics
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
MODELS_DIR = os.path.join(HERE, "..", "..", "tools", "pytorch")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--arch", default="realtime")
    ap.add_argument("--batch", type=int, default=2)
    ap.add_argument("--steps", type=int, default=5)
    ap.add_argument("--warmup", type=int, default=1)
    ap.add_argument("--grid", default="60,36,60")
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()
    if os.environ.get("GLIBC_TUNABLES") != "glibc.malloc.hugetlb=1":
        env = dict(os.environ, GLIBC_TUNABLES="glibc.malloc.hugetlb=1")
        os.execve(sys.executable, [sys.executable] + sys.argv, env)

    import numpy as np
    import torch
    import torch.nn.functional as F

    sys.path.insert(0, MODELS_DIR)
    import ssc_models  # noqa: E402

    torch.set_num_threads(args.threads)
    torch.backends.mkldnn.enabled = True
    gx, gy, gz = (int(v) for v in args.grid.split(","))
    torch.manual_seed(0)
    net = ssc_models.build(args.arch).train()
    opt = torch.optim.SGD(net.parameters(), lr=0.01, momentum=0.9, weight_decay=5e-4)
    rng = np.random.default_rng(11)
    x = torch.from_numpy(rng.uniform(-1, 1, (args.batch, 1, gz, gy, gx)).astype(np.float32))
    times = []
    loss = 0.0
    labels = weights = None
    for k in range(args.warmup + args.steps):
        t0 = time.perf_counter()
        opt.zero_grad()
        out = net(x)
        total = 0.0
        for role, t in out.items():
            if labels is None:  # same distribution as bench_train: ids 0..11, weights 0..2
                shape = (t.shape[0],) + tuple(t.shape[2:])
                labels = torch.from_numpy(rng.integers(0, 12, shape).astype(np.int64))
                weights = torch.from_numpy(rng.integers(0, 3, shape).astype(np.float32))
            lab = labels % t.shape[1]
            ce = F.cross_entropy(t, lab, reduction="none")
            total = total + (ce * weights).sum() / weights.sum()
        total.backward()
        opt.step()
        loss = float(total.item())
        dt = time.perf_counter() - t0
        if k >= args.warmup:
            times.append(dt)
    print("impl pytorch arch %s batch %d threads %d grid %s median_s %.4f min_s %.4f max_s %.4f steps %d loss %.6f"
          % (args.arch, args.batch, args.threads, args.grid, statistics.median(times), min(times), max(times),
             args.steps, loss))


if __name__ == "__main__":
    main()
