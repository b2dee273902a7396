"""Full-size golden check through the command line: PyTorch random weights on
the architecture's full input grid, `ssc convert`, `ssc run`, logits compared.

    /usr/bin/python3 tools/pytorch/full_size_check.py --ssc build/bin/ssc \
        --arch sscnet [--ranks 1,2,3] [--seed 0] [--work DIR] [--format pt|safetensors|npz]

Too slow for the test suite (a PyTorch SSCNet forward at 240x144x240 takes
seconds); tests/engine/test_models_golden.cpp runs the same comparison on small
grids. Prints the errors and timings; exits 1 when a check fails.
"""
import argparse
import os
import subprocess
import sys
import tempfile
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))


def run(cmd):
    t = time.time()
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode != 0:
        sys.stderr.write("failed: %s\n%s%s" % (" ".join(cmd), r.stdout, r.stderr))
        raise SystemExit(1)
    return time.time() - t


def main(argv):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--ssc", required=True, help="path to the ssc program")
    ap.add_argument("--arch", required=True)
    ap.add_argument("--ranks", default="1,2,3")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--format", default="pt", choices=["pt", "safetensors", "npz"])
    ap.add_argument("--work", help="directory for the files (default: a temporary one)")
    args = ap.parse_args(argv)
    work = args.work or tempfile.mkdtemp(prefix="ssc-full-")
    cgs = args.arch.startswith("cgs-")

    t_gold = run([sys.executable, os.path.join(HERE, "make_golden.py"), "--arch", args.arch, "--ranks", args.ranks,
                  "--seed", str(args.seed), "--out", work])
    conv = [args.ssc, "convert", "--arch", args.arch, "--in", os.path.join(work, "model." + args.format),
            "--out", os.path.join(work, "model.sscm")]
    if cgs:
        conv += ["--ranks", args.ranks]
    t_conv = run(conv)
    t_run = run([args.ssc, "run", "--model", os.path.join(work, "model.sscm"), "--input",
                 os.path.join(work, "input.npy"), "--out", os.path.join(work, "ssc_fine.npy")])

    ref = np.load(os.path.join(work, "fine.npy"))
    got = np.load(os.path.join(work, "ssc_fine.npy"))
    ok = ref.shape == got.shape
    if ok:
        scale = float(np.abs(ref).max())
        err = float(np.abs(ref - got).max())
        agree = float((ref.argmax(0) == got.argmax(0)).mean())
        ok = err <= 1e-4 * scale and agree >= 0.9999
        print("%s: fine %s max abs err %.3g (scale %.3g, ratio %.2e), argmax agreement %.6f" %
              (args.arch, ref.shape, err, scale, err / scale, agree))
    else:
        print("%s: shape mismatch %s vs %s" % (args.arch, ref.shape, got.shape))
    print("times: make_golden (torch, incl. import and file writes) %.1f s, ssc convert %.1f s, ssc run %.1f s" %
          (t_gold, t_conv, t_run))
    print("work dir:", work)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
