"""Side-by-side training-step timing: ssc (build/bin/bench_train) and the PyTorch
peer (train_step_peer.py, best configuration) run alternately, --rounds times
per configuration, so both see the same machine load. Reports, per
configuration, the median over rounds of each side's per-round median step time
and the ratio ssc / PyTorch (below 1: ssc is faster).

    python3 benchmarks/peer/train_step_compare.py --bench build/bin/bench_train
        [--arch realtime --arch cgs-realtime] [--batch 2 --batch 16] [--rounds 3]
        [--steps 3] [--warmup 1] [--threads 2]
"""
import argparse
import os
import statistics
import subprocess
import sys

HERE = os.path.dirname(os.path.abspath(__file__))


def run(cmd):
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode != 0:
        sys.exit("failed: %s\n%s%s" % (" ".join(cmd), r.stdout, r.stderr))
    line = [l for l in r.stdout.splitlines() if l.startswith("impl ")][-1].split()
    return dict(zip(line[0::2], line[1::2]))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--bench", required=True)
    ap.add_argument("--python", default="/usr/bin/python3")
    ap.add_argument("--arch", action="append")
    ap.add_argument("--batch", action="append", type=int)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--steps", type=int, default=3)
    ap.add_argument("--warmup", type=int, default=1)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--grid", default="60,36,60")
    args = ap.parse_args()
    common = ["--steps", str(args.steps), "--warmup", str(args.warmup), "--threads", str(args.threads),
              "--grid", args.grid]
    print("| arch | batch | ssc median step (s) | PyTorch median step (s) | ssc / PyTorch |")
    print("|---|---|---|---|---|")
    for arch in args.arch or ["realtime", "cgs-realtime"]:
        for batch in args.batch or [2, 16]:
            cfg = ["--arch", arch, "--batch", str(batch)] + common
            ours, peer = [], []
            for _ in range(args.rounds):
                ours.append(float(run([args.bench] + cfg)["median_s"]))
                peer.append(float(run([args.python, os.path.join(HERE, "train_step_peer.py")] + cfg)["median_s"]))
            a, b = statistics.median(ours), statistics.median(peer)
            print("| %s | %d | %.3f (%s) | %.3f (%s) | %.2f |" % (
                arch, batch, a, " ".join("%.2f" % v for v in ours), b, " ".join("%.2f" % v for v in peer), a / b),
                flush=True)


if __name__ == "__main__":
    main()
