#!/usr/bin/env bash
# One shard of a sweep per Slurm array task; merge the folders when all are done.
#
#   sbatch --array=1-16 scripts/slurm-array.sh sweeps/certification-hot-day.toml
#   eha-sweep merge results/certification-hot-day.shard-*-of-16 --out results/certification-hot-day
#
# Array task ids must run 1..N (Slurm's --array=1-N). EHA_SWEEP names the
# binary (default: target/release/eha-sweep of this checkout).
#SBATCH --job-name=eha-sweep
#SBATCH --cpus-per-task=16
#SBATCH --time=02:00:00
#SBATCH --output=eha-sweep-%A_%a.log
set -euo pipefail
sweep="${1:?usage: sbatch --array=1-N scripts/slurm-array.sh SWEEP.toml [OUT_PREFIX]}"
k="${SLURM_ARRAY_TASK_ID:?run as a Slurm job array (sbatch --array=1-N)}"
n="${SLURM_ARRAY_TASK_COUNT:?run as a Slurm job array (sbatch --array=1-N)}"
prefix="${2:-results/$(basename "$sweep" .toml)}"
bin="${EHA_SWEEP:-$(dirname "$0")/../target/release/eha-sweep}"
exec "$bin" run "$sweep" --shard "$k/$n" --threads "${SLURM_CPUS_PER_TASK:-1}" \
    --out "$prefix.shard-$k-of-$n" --quiet
