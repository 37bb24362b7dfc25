#!/usr/bin/env bash
# Generate a viewmap dataset with a Slurm job array: one array task per
# shard. Every task writes only its own scene folders and its shard
# manifest; the task that finds the dataset complete writes manifest.json
# (or run `viewmap index DIR` afterwards). Reruns resume: complete scenes
# are verified and skipped.
#
#   sbatch --array=0-31 tools/slurm_generate.sh scenes/dataset.toml /shared/data/viewmap
#
# viewmap reads SLURM_ARRAY_TASK_ID / SLURM_ARRAY_TASK_COUNT (minus
# SLURM_ARRAY_TASK_MIN) as its --shard K/N, so the array size is the shard
# count. The output folder must be on a file system all nodes share.
#SBATCH --job-name=viewmap-generate
#SBATCH --cpus-per-task=8
#SBATCH --mem=4G
#SBATCH --time=02:00:00
#SBATCH --output=viewmap-generate-%A_%a.log
set -euo pipefail
CONFIG=${1:?usage: sbatch --array=0-N tools/slurm_generate.sh CONFIG OUT_DIR}
OUT=${2:?usage: sbatch --array=0-N tools/slurm_generate.sh CONFIG OUT_DIR}
VIEWMAP=${VIEWMAP:-viewmap}   # path to the viewmap binary (cargo build --release)
exec "$VIEWMAP" generate --config "$CONFIG" --out "$OUT" --jobs "${SLURM_CPUS_PER_TASK:-1}" --quiet
