#!/usr/bin/env bash
# Run `viewmap bench` with a Slurm job array: one array task per shard of
# the scene list. Every task writes only its own scenes' results
# (OUT/scenes/NNNNNN, each written atomically when the scene finishes);
# a rerun resumes where a task stopped. When the array is done, one run
# without --shard merges them and writes results.json, report.md and the
# plots (it runs no scene that is already there):
#
#   sbatch --array=0-26 tools/slurm_bench.sh paper /shared/bench
#   sbatch --dependency=afterok:<array job id> --wrap "viewmap bench --preset paper --out /shared/bench"
#
# viewmap reads SLURM_ARRAY_TASK_ID / SLURM_ARRAY_TASK_COUNT as its
# --shard K/N. The output folder must be on a file system all nodes share.
# The bundled networks are found next to the source tree the binary was
# built from, or under $VIEWMAP_MODELS (view.vmnet, map.vmnet). Noise-study
# scenes (bench.noise_scenes) take several times longer than the others
# and need about 8 GB of memory in the paper preset.
#SBATCH --job-name=viewmap-bench
#SBATCH --cpus-per-task=8
#SBATCH --mem=12G
#SBATCH --time=02:00:00
#SBATCH --output=viewmap-bench-%A_%a.log
set -euo pipefail
PRESET=${1:?usage: sbatch --array=0-N tools/slurm_bench.sh quick|paper OUT_DIR [viewmap bench flags]}
OUT=${2:?usage: sbatch --array=0-N tools/slurm_bench.sh quick|paper OUT_DIR [viewmap bench flags]}
shift 2
VIEWMAP=${VIEWMAP:-viewmap}   # path to the viewmap binary (cargo build --release)
exec "$VIEWMAP" bench --preset "$PRESET" --out "$OUT" --quiet "$@"
