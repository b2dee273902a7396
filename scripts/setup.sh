#!/usr/bin/env bash
# One-command set-up for a fresh Debian 12 machine (run as root):
#   bash scripts/setup.sh demo   installs what is missing, builds, runs the main job
#   bash scripts/setup.sh test   installs what is missing, builds, runs the test suite
# Idempotent: installs only missing packages and rebuilds only what changed.
set -euo pipefail
cd "$(dirname "$0")/.."

mode="${1:-}"
case "$mode" in
  demo|test|build) shift ;;
  *) echo "usage: bash scripts/setup.sh demo|test|build [args for the demo]" >&2; exit 2 ;;
esac

packages=(
  build-essential cmake ninja-build pkg-config ccache
  libeigen3-dev libembree-dev libcereal-dev doctest-dev libpng-dev zlib1g-dev libcli11-dev
  libopenmpi-dev openmpi-bin    # data-parallel training (ssc train under mpirun) and its test
  python3-torch python3-numpy   # golden tests and the PyTorch peer benchmark only
  qemu-user                     # scripts/emulated_cpus.sh: the binaries on CPUs without AVX-512
)
missing=()
for p in "${packages[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if [ ${#missing[@]} -gt 0 ]; then
  echo "setup: installing ${missing[*]}" >&2
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -qq
  apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
fi

[ -f build/CMakeCache.txt ] || cmake --preset release >/dev/null
cmake --build --preset release -j "$(nproc)"

case "$mode" in
  demo) exec bash scripts/demo.sh "$@" ;;
  test) exec ctest --preset release "$@" ;;
  build) ;;
esac
