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
# (the logits differ in their last bits between ISAs, the labels do not), and
# test cases that compare the fast code with its reference or definition. Test cases that start child processes are left
# out: under qemu-user the child runs natively.
#
#   bash scripts/emulated_cpus.sh [BUILD_DIR]      (default: build)
set -euo pipefail
cd "$(dirname "$0")/.."
build="${1:-build}"
command -v qemu-x86_64 >/dev/null || { echo "emulated_cpus: qemu-x86_64 not found (apt-get install qemu-user)" >&2; exit 1; }
for b in bench_preprocess ssc test_kernels test_formats test_scenes; do
  [ -x "$build/bin/$b" ] || { echo "emulated_cpus: $build/bin/$b not built" >&2; exit 1; }
done

sums() {  # the three checksums and the ISA from bench_preprocess --json
  /usr/bin/python3 -c 'import json, sys
d = json.load(sys.stdin)
print(d["isa"], d["tsdf_fnv"], d["region_bin_fnv"], d["region_nogt_fnv"])'
}
native="$("$build/bin/bench_preprocess" --runs 1 --warmup 0 --json | sums)"
echo "native:  $native"
read -r _ want <<<"$native"
sample=../shared/data/nyu-sample/NYU0001_0000
tmp="$(mktemp -d)"
trap 'rm -rf "$tmp"' EXIT
infer() {  # CPU-or-native policy: labels into $tmp
  local who="$1" policy="$2"
  shift 2
  "$@" "$build/bin/ssc" infer --model models/realtime.sscm --depth "$sample.png" --bin "$sample.bin" \
    --policy "$policy" --out "$tmp/$who-$policy.npy" --quiet 2>/dev/null
}
for policy in dense frustum; do infer native "$policy"; done

# Test cases with child processes (SSC_ISA re-runs, the scalar-path children).
skip='*SSC_ISA*,*scalar_path*,*scalar_and_vector*,*dispatches*'
# CPU model -> the engine's ISA there (x86-64-v3, v2, baseline).
for entry in Haswell:avx2 Nehalem:portable qemu64:portable; do
  cpu="${entry%%:*}" isa="${entry##*:}"
  q=(qemu-x86_64 -cpu "$cpu")
  got="$("${q[@]}" "$build/bin/bench_preprocess" --runs 1 --warmup 0 --json 2>/dev/null | sums)"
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
  cases=("$build/bin/test_formats -tc=*tsdf*,*edt*"
         "$build/bin/test_scenes -tc=fast_region_equals_the_code_definition_on_the_nyu_sample,fast_region_is_identical*")
  # The convolution kernels against their references (AVX2 here, portable elsewhere).
  [ "$cpu" = Haswell ] && cases+=("$build/bin/test_kernels -tce=$skip")
  for c in "${cases[@]}"; do
    # shellcheck disable=SC2086  # the case's words
    if ! out="$("${q[@]}" $c 2>&1)"; then
      echo "$out" | grep -v "TCG doesn't support" >&2
      echo "emulated_cpus: $cpu: $c failed" >&2
      exit 1
    fi
    echo "$cpu: $(echo "$out" | grep -E '^\[doctest\] test cases' | tr -s ' ') ($c)"
  done
done
echo "emulated_cpus: the same F-TSDF, regions and labels, and the tests passed, on Haswell (AVX2), Nehalem and qemu64"
