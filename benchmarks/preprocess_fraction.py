#!/usr/bin/env python3
"""Issue 5's preprocessing target, measured: F-TSDF + evaluated region against
the frame of the Real-Time models.

Each round runs, alternated in one process tree on this machine:
  bench_preprocess --json                 (F-TSDF, region with the .bin, region without ground truth,
                                           region from codes computed earlier: ssc infer --codes)
  ssc bench --model M --policy frustum --depth F --bin B
                                          (forward on the NYU frame in its .bin region; fixed, so the plan is cached)
  ssc bench --model M --policy frustum    (forward on built-in NYU-style scenes cycled: a new plan every run)
  ssc bench --model M --policy frustum --depth F --bin B --observed
                                          (forward on the NYU frame in its region without ground truth)
  ssc bench --model M --policy dense --depth F --bin B
                                          (forward on the NYU frame, every voxel: no region to compute)
for every model given. Each row pairs a forward with the preprocessing it
needs (the dense policy needs the F-TSDF only); the fraction is
preprocessing / (preprocessing + forward), with medians over the rounds (each
figure itself a median of its runs). The region from codes computed earlier
(`ssc masks --res 60`, then `ssc infer --codes`) is the .bin's region bit for
bit (bench_preprocess checks it), so it is paired with the same forward.

  benchmarks/preprocess_fraction.py [--build build] [--models realtime,cgs-realtime] [--rounds 3]
                                    [--runs 20] [--threads 2] [--out PREFIX]

--out PREFIX writes PREFIX.md, PREFIX.json and PREFIX.csv (Markdown is also printed).
Standard library only.
"""
import argparse
import csv
import datetime
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def run_json(cmd, json_path=None):
    out = subprocess.run(cmd, check=True, capture_output=True, text=True)
    if json_path:
        with open(json_path) as f:
            return json.load(f)
    return json.loads(out.stdout)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--build", default=os.path.join(ROOT, "build"))
    ap.add_argument("--models", default="realtime,cgs-realtime")
    ap.add_argument("--sample", default=os.environ.get("SSC_NYU_SAMPLE", os.path.join(ROOT, "..", "shared", "data", "nyu-sample")))
    ap.add_argument("--frame", default="NYU0001_0000")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--runs", type=int, default=20)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--out", default=None)
    a = ap.parse_args()
    ssc = os.path.join(a.build, "bin", "ssc")
    bench = os.path.join(a.build, "bin", "bench_preprocess")
    depth = os.path.join(a.sample, a.frame + ".png")
    binf = os.path.join(a.sample, a.frame + ".bin")
    for p in (ssc, bench, depth, binf):
        if not os.path.exists(p):
            sys.exit(f"preprocess_fraction: {p}: not found")
    models = [m for m in a.models.split(",") if m]
    pre = {"tsdf": [], "region_bin": [], "region_nogt": [], "region_codes": []}
    kinds_all = ["nyu", "scenes", "observed", "dense"]
    fwd = {m: {k: [] for k in kinds_all} for m in models}
    steps = a.rounds * (1 + len(kinds_all) * len(models))
    done = 0
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(a.rounds):
            for m in [None] + models:
                kinds = ["pre"] if m is None else kinds_all
                for kind in kinds:
                    done += 1
                    print(f"\r[{done}/{steps}] round {r + 1}: {'preprocessing' if m is None else m + ' ' + kind}   ",
                          end="", file=sys.stderr, flush=True)
                    if m is None:
                        d = run_json([bench, "--sample", a.sample, "--frame", a.frame, "--runs", str(2 * a.runs),
                                      "--threads", str(a.threads), "--json"])
                        for k in pre:  # (an older bench_preprocess has no region_codes)
                            if k in d:
                                pre[k].append(d[k]["median_ms"])
                        continue
                    jp = os.path.join(tmp, "b.json")
                    cmd = [ssc, "bench", "--model", os.path.join(ROOT, "models", m + ".sscm"),
                           "--policy", "dense" if kind == "dense" else "frustum",
                           "--runs", str(a.runs), "--profile-runs", "0", "--threads", str(a.threads), "--json", jp]
                    if kind != "scenes":
                        cmd += ["--depth", depth, "--bin", binf]
                    if kind == "observed":
                        cmd += ["--observed"]
                    d = run_json(cmd, jp)
                    fwd[m][kind].append(1e3 * d["median_s"])
    print("", file=sys.stderr)
    med = statistics.median
    p_tsdf, p_bin, p_nogt = med(pre["tsdf"]), med(pre["region_bin"]), med(pre["region_nogt"])
    p_codes = med(pre["region_codes"]) if pre["region_codes"] else None
    rows = []
    cases = (("nyu", "frustum", "NYU frame (region fixed, plan cached)", "with the .bin", p_tsdf + p_bin),
             ("scenes", "frustum", "built-in scenes (new plan per run)", "with the .bin", p_tsdf + p_bin),
             ("nyu", "frustum", "NYU frame (region fixed, plan cached)", "the .bin's, from codes computed earlier",
              None if p_codes is None else p_tsdf + p_codes),
             ("observed", "frustum", "NYU frame (region fixed, plan cached)", "without ground truth", p_tsdf + p_nogt),
             ("dense", "dense", "NYU frame", "none (F-TSDF only)", p_tsdf))
    for m in models:
        for kind, policy, label, region, pms in cases:
            if pms is None:
                continue
            f = med(fwd[m][kind])
            rows.append({"model": m, "policy": policy, "frame": label, "region": region, "preprocess_ms": round(pms, 3),
                         "forward_ms": round(f, 3), "fraction": round(pms / (pms + f), 4)})
    when = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    head = (f"## F-TSDF + region against the frame ({when})\n\n"
            f"{platform.node()}, {os.cpu_count()} CPUs, {a.threads} threads; {a.rounds} rounds alternated; "
            f"frame {a.frame}. Preprocessing medians: F-TSDF {p_tsdf:.3f} ms, region with the .bin {p_bin:.3f} ms, "
            f"without ground truth {p_nogt:.3f} ms, from codes computed earlier "
            f"{'-' if p_codes is None else f'{p_codes:.3f}'} ms (per round: F-TSDF "
            f"{pre['tsdf']}, .bin {pre['region_bin']}, no ground truth {pre['region_nogt']}, codes "
            f"{pre['region_codes']}).\n\n")
    md = head + "| model | policy | forward measured on | region | F-TSDF + region ms | forward ms | fraction of the frame |\n"
    md += "|---|---|---|---|---:|---:|---:|\n"
    for x in rows:
        md += (f"| {x['model']} | {x['policy']} | {x['frame']} | {x['region']} | {x['preprocess_ms']:.2f} | "
               f"{x['forward_ms']:.2f} | {100 * x['fraction']:.1f}% |\n")
    print(md)
    if a.out:
        def write(path, fill):  # a temporary file, then renamed: no half-written output
            with open(path + ".tmp", "w", newline="") as f:
                fill(f)
            os.replace(path + ".tmp", path)

        def fill_csv(f):
            w = csv.DictWriter(f, fieldnames=list(rows[0].keys()))
            w.writeheader()
            w.writerows(rows)

        write(a.out + ".md", lambda f: f.write(md))
        write(a.out + ".json", lambda f: json.dump({"date": when, "threads": a.threads, "rounds": a.rounds,
                                                     "preprocess_rounds_ms": pre, "forward_rounds_ms": fwd,
                                                     "rows": rows}, f, indent=1))
        write(a.out + ".csv", fill_csv)


if __name__ == "__main__":
    main()
