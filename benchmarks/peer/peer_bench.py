"""The PyTorch peer for `ssc bench`: the same architectures (tools/pytorch/ssc_models.py)
timed in PyTorch on the CPU, in its best configuration and as installed.

    /usr/bin/python3 benchmarks/peer/peer_bench.py --arch realtime [--arch ...|--all]
        [--config best|installed|both] [--runs 20] [--warmup 2] [--weights model.pt]
        [--input tsdf.npy] [--grid z,y,x] [--json out.json]

Configurations (each runs in its own child process, so the environment and
the peak RSS are that configuration's alone):
  best       torch.set_num_threads(2), torch.no_grad(), oneDNN (mkldnn) on, and
             GLIBC_TUNABLES=glibc.malloc.hugetlb=1 in the child's environment
             (first-touch page faults are slow on these VMs)
  installed  torch's defaults (its own thread count, no malloc tunable), no_grad
Reported per run set: FPS median and min..max of --runs forward passes after
--warmup, peak RSS (ru_maxrss of the child), GFLOP of the conv layers
(2 x MAC, counted with hooks on one pass), and, timed in a separate pass with
forward hooks, the time spent in ConvTranspose3d layers (PyTorch 1.13 runs them
on a slow path) and in Conv3d layers.

Weights: --weights loads a state_dict (e.g. from tools/pytorch/make_golden.py,
the same tensors `ssc convert` turns into the .sscm that ssc runs); without it
the modules keep PyTorch's random initialisation (speed does not depend on it).
"""
import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
MODELS_DIR = os.path.join(HERE, "..", "..", "tools", "pytorch")


def worker(args):
    import numpy as np
    import torch

    sys.path.insert(0, MODELS_DIR)
    import ssc_models  # noqa: E402

    if args.config == "best":
        torch.set_num_threads(2)
    torch.backends.mkldnn.enabled = True
    net = ssc_models.build(args.arch).eval()
    if args.weights:
        state = torch.load(args.weights, map_location="cpu")
        net.load_state_dict(state)
    grid = tuple(int(v) for v in args.grid.split(",")) if args.grid else ssc_models.input_grid(args.arch)
    if args.input:
        x = torch.from_numpy(np.load(args.input).astype(np.float32))
        x = x.reshape(1, 1, *x.shape[-3:])
    else:
        g = torch.Generator().manual_seed(1)
        u = torch.rand(grid, generator=g)
        x = torch.where(u < 0.5, torch.rand(grid, generator=g) * 2 - 1, torch.full(grid, 0.001))
        x = torch.where(u > 0.95, torch.ones(grid), x).reshape(1, 1, *grid)
    params = sum(p.numel() for p in net.parameters())

    flops = {"conv": 0, "deconv": 0}
    timing = {"conv": 0.0, "deconv": 0.0}
    starts = {}

    def count_hook(mod, inp, out):
        k = 1
        for v in mod.kernel_size:
            k *= v
        if isinstance(mod, torch.nn.ConvTranspose3d):
            flops["deconv"] += 2 * inp[0].numel() * mod.out_channels * k // mod.groups
        else:
            flops["conv"] += 2 * out.numel() * (mod.in_channels // mod.groups) * k

    def pre_time(mod, inp):
        starts[id(mod)] = time.perf_counter()

    def post_time(mod, inp, out):
        kind = "deconv" if isinstance(mod, torch.nn.ConvTranspose3d) else "conv"
        timing[kind] += time.perf_counter() - starts[id(mod)]

    convs = [m for m in net.modules() if isinstance(m, (torch.nn.Conv3d, torch.nn.ConvTranspose3d))]
    with torch.no_grad():
        handles = [m.register_forward_hook(count_hook) for m in convs]
        net(x)
        for h in handles:
            h.remove()
        for _ in range(args.warmup):
            net(x)
        times = []
        for _ in range(args.runs):
            t0 = time.perf_counter()
            net(x)
            times.append(time.perf_counter() - t0)
        # Per-kind layer time in one extra pass with hooks (kept out of the FPS runs).
        handles = [m.register_forward_pre_hook(pre_time) for m in convs]
        handles += [m.register_forward_hook(post_time) for m in convs]
        t0 = time.perf_counter()
        net(x)
        hooked_total = time.perf_counter() - t0
        for h in handles:
            h.remove()
    med = statistics.median(times)
    res = {
        "peer": "pytorch " + torch.__version__,
        "arch": args.arch,
        "config": args.config,
        "threads": torch.get_num_threads(),
        "glibc_tunables": os.environ.get("GLIBC_TUNABLES", ""),
        "grid": list(grid),
        "params": params,
        "gflop_conv": flops["conv"] / 1e9,
        "gflop_deconv": flops["deconv"] / 1e9,
        "runs": args.runs,
        "median_s": med,
        "min_s": min(times),
        "max_s": max(times),
        "fps_median": 1.0 / med,
        "fps_min": 1.0 / max(times),
        "fps_max": 1.0 / min(times),
        "peak_rss_bytes": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024,
        "hooked_pass_s": hooked_total,
        "conv3d_s": timing["conv"],
        "convtranspose3d_s": timing["deconv"],
    }
    print(json.dumps(res))


def run_child(arch, config, args):
    env = dict(os.environ)
    env.pop("GLIBC_TUNABLES", None)
    if config == "best":
        env["GLIBC_TUNABLES"] = "glibc.malloc.hugetlb=1"
    cmd = ["/usr/bin/python3", os.path.abspath(__file__), "--worker", "--arch", arch, "--config", config,
           "--runs", str(args.runs), "--warmup", str(args.warmup)]
    for opt in ("weights", "input", "grid"):
        v = getattr(args, opt)
        if v:
            cmd += ["--" + opt, v]
    p = subprocess.run(cmd, env=env, capture_output=True, text=True)
    if p.returncode != 0:
        sys.stderr.write(p.stderr)
        raise SystemExit(f"peer_bench: {arch} ({config}) failed with exit code {p.returncode}")
    return json.loads(p.stdout.strip().splitlines()[-1])


def main(argv):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--arch", action="append", default=[])
    ap.add_argument("--all", action="store_true")
    ap.add_argument("--config", choices=["best", "installed", "both"], default="both")
    ap.add_argument("--runs", type=int, default=20)
    ap.add_argument("--warmup", type=int, default=2)
    ap.add_argument("--weights")
    ap.add_argument("--input")
    ap.add_argument("--grid", help="z,y,x instead of the architecture's input grid (quick checks only)")
    ap.add_argument("--json")
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.runs < 1 or args.warmup < 0:
        ap.error("--runs must be >= 1 and --warmup >= 0")
    if args.worker:
        if len(args.arch) != 1 or args.config == "both":
            ap.error("--worker runs one architecture in one configuration")
        args.arch = args.arch[0]
        worker(args)
        return
    archs = args.arch
    if args.all:
        sys.path.insert(0, MODELS_DIR)
        archs = ["sscnet", "edgenet-d", "realtime", "cgs-sscnet", "cgs-edgenet-d", "cgs-realtime"]
    if not archs:
        ap.error("give --arch A (repeatable) or --all")
    configs = ["best", "installed"] if args.config == "both" else [args.config]
    results = []
    print("| arch | config | threads | FPS median | FPS min..max | peak RSS MiB | GFLOP conv+deconv | ConvTranspose3d s |")
    print("|---|---|---|---|---|---|---|---|")
    for arch in archs:
        for config in configs:
            r = run_child(arch, config, args)
            results.append(r)
            print(f"| {arch} | {config} | {r['threads']} | {r['fps_median']:.3f} | {r['fps_min']:.3f}..{r['fps_max']:.3f} "
                  f"| {r['peak_rss_bytes'] / 2**20:.0f} | {r['gflop_conv'] + r['gflop_deconv']:.1f} "
                  f"| {r['convtranspose3d_s']:.3f} |", flush=True)
    if args.json:
        tmp = args.json + ".tmp." + str(os.getpid())
        with open(tmp, "w") as f:
            json.dump(results, f, indent=1)
        os.replace(tmp, args.json)


if __name__ == "__main__":
    main(sys.argv[1:])
