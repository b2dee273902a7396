#!/usr/bin/env bash
# The release binaries on CPUs without AVX-512, emulated by QEMU user mode
# (qemu-x86_64 -cpu MODEL; package qemu-user). On this project's AVX-512
# machines nothing else runs the code that other CPUs get:
# - the engine's own dispatch (SSC_ISA only caps it: it cannot make an AVX-512
#   machine report AVX2 alone);
# - GCC's target_clones (F-TSDF rows, the region's rows), which pick their
#   build by CPU at load time, whatever SSC_ISA says.
# Per CPU model: which ISA the engine chose, the F-TSDF and both regions of
# the NYU sample bit for bit against the native run (bench_preprocess's
# FNV-1a checksums), `ssc infer`'s labels of the sample with the bundled
# Real-Time model (dense and frustum) byte for byte against the native run's
# (the logits differ by a few 1e-6 between ISAs, the labels do not), and
# test cases that compare the fast code with its reference or definition.
# Test cases that start child processes (SSC_ISA re-runs, scalar-path
# children, the ssc and python3 programs) are left out: under qemu-user a
# child runs natively.
#
#   bash scripts/emulated_cpus.sh [BUILD_DIR]      (default: build)
set -euo pipefail
set -f  # the test filters below are doctest patterns, not file globs
cd "$(dirname "$0")/.."
build="${1:-build}"
command -v qemu-x86_64 >/dev/null || { echo "emulated_cpus: qemu-x86_64 not found (apt-get install qemu-user)" >&2; exit 1; }
for b in bench_preprocess ssc test_kernels test_formats test_scenes; do
  [ -x "$build/bin/$b" ] || { echo "emulated_cpus: $build/bin/$b not built" >&2; exit 1; }
done
sample="${SSC_NYU_SAMPLE:-../shared/data/nyu-sample}/NYU0001_0000"
[ -f "$sample.png" ] && [ -f "$sample.bin" ] || { echo "emulated_cpus: $sample.png/.bin not found (SSC_NYU_SAMPLE)" >&2; exit 1; }
export SSC_NYU_SAMPLE="${sample%/*}"
tmp="$(mktemp -d)"
trap 'rm -rf "$tmp"' EXIT

# Runs "$@", its output into $tmp/out; on failure prints it (without qemu's
# notes on CPU features TCG lacks) and exits.
run() {
  local what="$1"
  shift
  if ! "$@" >"$tmp/out" 2>&1; then
    grep -v "TCG doesn't support" "$tmp/out" >&2 || true
    echo "emulated_cpus: $what failed: $*" >&2
    exit 1
  fi
}
sums() {  # the ISA and the three checksums from bench_preprocess --json
  grep '^{' "$tmp/out" | /usr/bin/python3 -c 'import json, sys
d = json.load(sys.stdin)
print(d["isa"], d["tsdf_fnv"], d["region_bin_fnv"], d["region_nogt_fnv"])'
}
infer() {  # WHO POLICY [emulator...]: the labels into $tmp/WHO-POLICY.npy
  local who="$1" policy="$2"
  shift 2
  run "ssc infer --policy $policy ($who)" "$@" "$build/bin/ssc" infer --model models/realtime.sscm \
    --depth "$sample.png" --bin "$sample.bin" --policy "$policy" --out "$tmp/$who-$policy.npy" --quiet
}

run "bench_preprocess (native)" "$build/bin/bench_preprocess" --runs 1 --warmup 0 --json
native="$(sums)"
echo "native:  $native"
read -r _ want <<<"$native"
for policy in dense frustum; do infer native "$policy"; done

skip='*SSC_ISA*,*scalar_path*,*scalar_and_vector*,*dispatches*,ssc_bench_*'
# CPU model -> the engine's ISA there (x86-64-v3, v2, baseline).
for entry in Haswell:avx2 Nehalem:portable qemu64:portable; do
  cpu="${entry%%:*}" isa="${entry##*:}"
  q=(qemu-x86_64 -cpu "$cpu")
  run "bench_preprocess ($cpu)" "${q[@]}" "$build/bin/bench_preprocess" --runs 1 --warmup 0 --json
  got="$(sums)"
  echo "$cpu: $got"
  read -r got_isa got_sums <<<"$got"
  [ "$got_isa" = "$isa" ] || { echo "emulated_cpus: $cpu: the engine chose $got_isa, expected $isa" >&2; exit 1; }
  [ "$got_sums" = "$want" ] || { echo "emulated_cpus: $cpu: F-TSDF or region differs from the native run" >&2; exit 1; }
  for policy in dense frustum; do
    infer "$cpu" "$policy" "${q[@]}"
    cmp -s "$tmp/native-$policy.npy" "$tmp/$cpu-$policy.npy" ||
      { echo "emulated_cpus: $cpu: ssc infer --policy $policy labels differ from the native run" >&2; exit 1; }
  done
  echo "$cpu: ssc infer labels (dense, frustum) identical to the native run's"
  # Each case: a test binary and its doctest filter; the least number of test cases it must run.
  cases=("test_formats -tc=*tsdf*,*edt* 10"
         "test_scenes -tc=fast_region_equals_the_code_definition_on_the_nyu_sample,fast_region_is_identical* 2")
  if [ "$cpu" = Haswell ]; then
    # Blocks near the camera plane (the sample voxel and the surface marks),
    # images down to one pixel (the clamped last column and row; about 30 s
    # under TCG), and the convolution kernels against their references (AVX2 here).
    cases+=("test_scenes -tc=fast_region_equals_the_code_definition_with_isolated* 1"
            "test_scenes -tc=fast_region_equals_the_code_definition_on_narrow* 1"
            "test_kernels -tce=$skip 20")
  fi
  for c in "${cases[@]}"; do
    read -r bin filter least <<<"$c"
    run "$bin $filter ($cpu)" "${q[@]}" "$build/bin/$bin" "$filter"
    line="$(grep -E '^\[doctest\] test cases' "$tmp/out" | tr -s ' ')"
    passed="$(echo "$line" | sed -E 's/.*\| ([0-9]+) passed.*/\1/')"
    [ "$passed" -ge "$least" ] ||
      { echo "emulated_cpus: $cpu: $bin $filter ran $passed test cases, expected at least $least" >&2; exit 1; }
    echo "$cpu: $line ($bin $filter)"
  done
done
echo "emulated_cpus: the same F-TSDF, regions and labels, and the tests passed, on Haswell (AVX2), Nehalem and qemu64"
