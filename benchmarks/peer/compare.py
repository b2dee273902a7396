"""ssc against the PyTorch peer, side by side in one run.

    /usr/bin/python3 benchmarks/peer/compare.py --ssc build/bin/ssc [--arch A ...|--all]
        [--models-dir D] [--rounds 2] [--runs 20] [--threads 2] [--policy dense,frustum] [--precision fp32,bf16]
        [--profile-runs 1] [--depth FRAME.png --bin FRAME.bin [--observed]]
        [--format md|json|csv] [--out FILE]

For each round and each model it runs `ssc bench` (once per policy x precision
asked for) and then the peer
(peer_bench.py, best configuration, and the as-installed one on the first
round), alternating so that both see the same machine state; the loaded
2-core VMs drift over seconds. The table reports, per model, the median over
rounds of each side's median FPS, their ratio (ssc / PyTorch best), and peak
memory of each (ssc's VmHWM, the peer's ru_maxrss).

With --models-dir D, ssc runs D/<arch>.sscm and the peer loads D/<arch>.pt
(the same weights, e.g. make_golden.py output converted with `ssc convert`);
without it both sides use random weights (speed does not depend on them).

Input: by default ssc bench's own (a random F-TSDF-like volume for dense, its
built-in NYU-like scenes for frustum) and the peer's random volume. With
--depth/--bin (an SSCNet frame, e.g. one of NYUv2's), ssc bench computes that
frame's F-TSDF (and, for frustum, its evaluated region: the voxels ssc eval
scores, or with --observed the region without ground truth) as ssc infer does,
and the peer runs on the same frame's F-TSDF, written by `ssc tsdf` at each
model's input grid with the architecture's default settings (0.24 m
truncation; EdgeNet's variant for the EdgeNet-D models). A model of
--models-dir with other F-TSDF settings gets a slightly different peer input;
PyTorch's dense speed does not depend on the values.
"""
import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile

HERE = os.path.dirname(os.path.abspath(__file__))
ARCHS = ["sscnet", "edgenet-d", "realtime", "cgs-sscnet", "cgs-edgenet-d", "cgs-realtime"]


def run_ssc(args, arch, policy, precision, tmpdir):
    out = os.path.join(tmpdir, f"ssc-{arch}-{policy}-{precision}.json")
    cmd = [args.ssc, "bench", "--threads", str(args.threads), "--runs", str(args.runs), "--policy", policy,
           "--precision", precision, "--profile-runs", str(args.profile_runs), "--json", out]
    cmd += ["--model", os.path.join(args.models_dir, arch + ".sscm")] if args.models_dir else ["--arch", arch]
    if args.depth:
        cmd += ["--depth", args.depth, "--bin", args.bin]
        if args.observed and policy == "frustum":
            cmd += ["--observed"]
    p = subprocess.run(cmd, capture_output=True, text=True)
    if p.returncode != 0:
        raise SystemExit(f"compare: ssc bench failed for {arch}: {p.stderr.strip()}")
    with open(out) as f:
        return json.loads(f.read())


def peer_input(args, arch, tmpdir):
    """The frame's F-TSDF at the model's input grid (as ssc builds it for that model), or None."""
    if not args.depth:
        return None
    realtime = arch.endswith("realtime")
    variant = "edgenet" if arch.endswith("edgenet-d") else "sscnet"
    grid = "60" if realtime else "240"
    out = os.path.join(tmpdir, f"input-{grid}-{variant}.npy")
    if not os.path.exists(out):
        cmd = [args.ssc, "tsdf", "--depth", args.depth, "--bin", args.bin, "--grid", grid, "--variant", variant,
               "--truncation", "0.24", "--out", out]
        p = subprocess.run(cmd, capture_output=True, text=True)
        if p.returncode != 0:
            raise SystemExit(f"compare: ssc tsdf failed for {arch}: {p.stderr.strip()}")
    return out


def run_peer(args, arch, config, tmpdir):
    out = os.path.join(tmpdir, f"peer-{arch}-{config}.json")
    runs = args.installed_runs if config == "installed" and args.installed_runs else args.runs
    cmd = ["/usr/bin/python3", os.path.join(HERE, "peer_bench.py"), "--arch", arch, "--config", config,
           "--runs", str(runs), "--json", out]
    if args.models_dir:
        cmd += ["--weights", os.path.join(args.models_dir, arch + ".pt")]
    inp = peer_input(args, arch, tmpdir)
    if inp:
        cmd += ["--input", inp]
    p = subprocess.run(cmd, capture_output=True, text=True)
    if p.returncode != 0:
        raise SystemExit(f"compare: peer failed for {arch} ({config}): {p.stderr.strip()}")
    with open(out) as f:
        return json.load(f)[0]


def main(argv):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--ssc", required=True)
    ap.add_argument("--arch", action="append", default=[])
    ap.add_argument("--all", action="store_true")
    ap.add_argument("--models-dir")
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--runs", type=int, default=20)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--installed-runs", type=int, default=0,
                    help="runs of the as-installed PyTorch configuration (default: --runs; it is the slow one)")
    ap.add_argument("--policy", default="dense",
                    help="ssc's policies, comma-separated (dense,frustum); frustum without a region uses ssc "
                         "bench's built-in NYU-like scenes")
    ap.add_argument("--precision", default="fp32", help="ssc's precisions, comma-separated (fp32,bf16)")
    ap.add_argument("--profile-runs", type=int, default=1,
                    help="profiled ssc runs (for the executed GFLOP; 0 = none)")
    ap.add_argument("--depth", help="an SSCNet depth frame (.png): both sides run on its F-TSDF; frustum in its region")
    ap.add_argument("--bin", help="the frame's .bin (pose, origin, and the room of the evaluated region)")
    ap.add_argument("--observed", action="store_true",
                    help="with --depth/--bin, frustum: the region without ground truth (as ssc infer --pose/--origin)")
    ap.add_argument("--format", choices=["md", "json", "csv"], default="md")
    ap.add_argument("--out", help="write the table in --format to this file")
    ap.add_argument("--md", help="also write the Markdown table here")
    ap.add_argument("--json", help="also write the JSON rows here")
    ap.add_argument("--csv", help="also write the CSV rows here")
    args = ap.parse_args(argv)
    archs = ARCHS if args.all else args.arch
    if not archs:
        ap.error("give --arch A (repeatable) or --all")
    if args.rounds < 1:
        ap.error("--rounds must be >= 1")
    if bool(args.depth) != bool(args.bin):
        ap.error("--depth and --bin go together")
    if args.observed and not args.depth:
        ap.error("--observed needs --depth/--bin")
    for path in (args.depth, args.bin):
        if path and not os.path.isfile(path):
            ap.error(f"{path}: no such file")
    policies = [p for p in args.policy.split(",") if p]
    precisions = [p for p in args.precision.split(",") if p]
    configs = [(po, pr) for po in policies for pr in precisions]
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        data = {a: {"ssc": {c: [] for c in configs}, "best": [], "installed": []} for a in archs}
        for rnd in range(args.rounds):
            for arch in archs:
                for c in configs:
                    data[arch]["ssc"][c].append(run_ssc(args, arch, c[0], c[1], tmp))
                data[arch]["best"].append(run_peer(args, arch, "best", tmp))
                if rnd == 0:
                    data[arch]["installed"].append(run_peer(args, arch, "installed", tmp))
                print(f"compare: round {rnd + 1} {arch} done", file=sys.stderr, flush=True)
        for arch in archs:
          for (policy, precision) in configs:
            d = dict(data[arch])
            d["ssc"] = data[arch]["ssc"][(policy, precision)]
            ssc_fps = statistics.median(r["fps_median"] for r in d["ssc"])
            best_fps = statistics.median(r["fps_median"] for r in d["best"])
            inst_fps = statistics.median(r["fps_median"] for r in d["installed"])
            rows.append({
                "arch": arch,
                "ssc_fps": ssc_fps,
                "pytorch_best_fps": best_fps,
                "pytorch_installed_fps": inst_fps,
                "ratio_vs_best": ssc_fps / best_fps,
                "ratio_vs_installed": ssc_fps / inst_fps,
                "ssc_peak_rss_mib": max(r["peak_rss_bytes"] for r in d["ssc"]) / 2**20,
                "pytorch_best_peak_rss_mib": max(r["peak_rss_bytes"] for r in d["best"]) / 2**20,
                "pytorch_convtranspose3d_s": statistics.median(r["convtranspose3d_s"] for r in d["best"]),
                "gflop_dense": d["ssc"][0]["gflop_dense"],
                # What ssc really computed (frustum skips voxels, padding taps are not work);
                # None from an ssc bench that predates the profiling hook.
                "gflop_executed": d["ssc"][0].get("gflop_executed"),
                "ssc_region_fraction": d["ssc"][0].get("region_fraction"),
                "input": (os.path.basename(args.depth) + (" (region without ground truth)"
                                                          if args.observed and policy == "frustum" else ""))
                         if args.depth else ("built-in scenes" if policy == "frustum" else "synthetic"),
                "rounds": args.rounds,
                "runs": args.runs,
                "threads": args.threads,
                "policy": policy,
                "precision": precision,
            })
    texts = {fmt: render(rows, fmt) for fmt in ("md", "json", "csv")}
    outs = [(args.out, args.format)] if args.out else []
    outs += [(getattr(args, fmt), fmt) for fmt in ("md", "json", "csv") if getattr(args, fmt)]
    for path, fmt in outs:
        tmpf = path + ".tmp." + str(os.getpid())
        with open(tmpf, "w") as f:
            f.write(texts[fmt])
        os.replace(tmpf, path)
    sys.stdout.write(texts[args.format])


def render(rows, fmt):
    if fmt == "json":
        return json.dumps(rows, indent=1) + "\n"
    if fmt == "csv":
        keys = list(rows[0].keys())
        return ",".join(keys) + "\n" + "".join(",".join(str(r[k]) for k in keys) + "\n" for r in rows)
    text = ("| model | policy | precision | input | GFLOP | ssc GFLOP executed | ssc FPS | PyTorch best FPS | ratio | PyTorch installed FPS "
            "| ssc MiB | PyTorch MiB | memory ratio | PyTorch ConvTranspose3d s |\n"
            "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|\n")
    for r in rows:
        gx = "-" if r["gflop_executed"] is None else f"{r['gflop_executed']:.1f}"
        text += (f"| {r['arch']} | {r['policy']} | {r['precision']} | {r['input']} | {r['gflop_dense']:.1f} | {gx} | {r['ssc_fps']:.3f} "
                 f"| {r['pytorch_best_fps']:.3f} | {r['ratio_vs_best']:.2f}x | {r['pytorch_installed_fps']:.3f} "
                 f"| {r['ssc_peak_rss_mib']:.0f} | {r['pytorch_best_peak_rss_mib']:.0f} "
                 f"| {r['ssc_peak_rss_mib'] / r['pytorch_best_peak_rss_mib']:.2f} "
                 f"| {r['pytorch_convtranspose3d_s']:.3f} |\n")
    return text


if __name__ == "__main__":
    main(sys.argv[1:])
