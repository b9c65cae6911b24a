#!/usr/bin/env bash
# On a machine with a real GPU: build in release, list the adapters, verify
# the committed sweeps GPU against CPU, and benchmark both backends, in
# under five minutes. Writes everything to ${OUT:-gpu-check}/ for
# docs/PERFORMANCE.md.
set -uo pipefail
cd "$(dirname "$0")/.."
out="${OUT:-gpu-check}"
mkdir -p "$out"
log() { echo "== $*" | tee -a "$out/summary.txt"; }
start=$(date +%s)
log "build"
cargo build --release --locked 2>&1 | tail -3 | tee -a "$out/summary.txt"
bin=target/release/eha-sweep
log "machine"
{ nproc; grep -m1 "model name" /proc/cpuinfo; command -v nvidia-smi >/dev/null && nvidia-smi --query-gpu=name,driver_version,memory.total --format=csv; } 2>&1 | tee -a "$out/summary.txt"
log "adapters"
$bin adapters 2>&1 | tee "$out/adapters.txt" | tee -a "$out/summary.txt"
status=0
for s in sweeps/paper-fig6.toml sweeps/certification-hot-day.toml sweeps/sensitivity.toml sweeps/conventional-pump.toml sweeps/bench-peers.toml sweeps/fluid-comparison.toml; do
    n=2000
    [ "$s" = sweeps/paper-fig6.toml ] && n=64
    log "verify $s --samples $n"
    timeout 120 $bin verify "$s" --samples "$n" > "$out/verify-$(basename "$s" .toml).txt" 2>&1
    rc=$?
    tail -1 "$out/verify-$(basename "$s" .toml).txt" | tee -a "$out/summary.txt"
    echo "exit $rc" | tee -a "$out/summary.txt"
    [ $rc -ne 0 ] && status=1
done
for n in 100000 1000000; do
    log "bench gpu $n variants"
    timeout 120 $bin bench sweeps/bench-peers.toml --backend gpu --variants "$n" --baseline 0 2>&1 | tail -1 | tee -a "$out/summary.txt"
done
log "bench gpu: the main job's whole pipeline, and the oil law's mission"
timeout 120 $bin bench sweeps/certification-hot-day.toml --backend gpu --pipeline --baseline 0 2>&1 | tail -1 | tee -a "$out/summary.txt"
timeout 120 $bin bench sweeps/fluid-comparison.toml --backend gpu --variants 10000 --baseline 0 2>&1 | tail -1 | tee -a "$out/summary.txt"
log "bench cpu 100000 variants (same machine, for the ratio)"
timeout 120 $bin bench sweeps/bench-peers.toml --backend cpu --variants 100000 2>&1 | tail -2 | tee -a "$out/summary.txt"
log "done in $(( $(date +%s) - start )) s"
exit $status
