#!/usr/bin/env bash
# The register-only f32 peak two ways on this CPU: `dha bench peaks` (pulp, Rust) and an
# independent C loop (koopman/bench/peak.c, gcc), on AVX2 and, where the CPU has it, AVX-512,
# at several chain counts. The fitted counts (AVX2 12, AVX-512 16) must agree with the C loop's
# best. Usage: koopman/bench/peak.sh [path/to/dha]
set -euo pipefail
cd "$(dirname "$0")/../.."
dha=${1:-target/release/dha}
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
echo "CPU: $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2- | sed 's/^ //'), family $(grep -m1 'cpu family' /proc/cpuinfo | awk '{print $NF}') model $(grep -m1 '^model\s' /proc/cpuinfo | awk '{print $NF}')"
echo "== dha bench peaks"
taskset -c 1 "$dha" bench peaks
echo "== the C loop (gcc -O3), GFLOP/s"
printf '%-8s' "chains"; for c in 8 10 12 14 16 20 24; do printf '%8s' "$c"; done; echo
isas=(avx2)
grep -qw avx512f /proc/cpuinfo && isas+=(avx512)
for isa in "${isas[@]}"; do
    printf '%-8s' "$isa"
    for c in 8 10 12 14 16 20 24; do
        if [[ $isa == avx512 ]]; then flags="-mavx512f -DWIDE"; else flags="-mavx2 -mfma"; fi
        # shellcheck disable=SC2086
        gcc -O3 $flags -DCHAINS="$c" koopman/bench/peak.c -o "$tmp/peak"
        printf '%8s' "$(taskset -c 1 "$tmp/peak")"
    done
    echo
done
