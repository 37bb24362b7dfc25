#!/usr/bin/env bash
# Our CPU tracer against Embree 3 on the same rays, side by side in one run
# (the machine's speed drifts by the hour, so only ratios within a run
# mean anything). Needs Debian's libembree-dev and a C compiler; not part
# of the build or the tests.
#
#   sudo apt-get install libembree-dev
#   tools/embree/compare.sh [OUT_DIR] [ROUNDS]
#
# For each scene (the held-out scene of benches/tracer_rays.rs, then the
# same scene with every triangle split into 16, about 290 k triangles) it
# writes the rays, then alternates, ROUNDS times: Embree single rays,
# Embree 16-ray packets, ours as 8-ray packets (the renderer's default
# without AVX-512), ours with 16-ray primary packets (the renderer's
# default with AVX-512F; the same as 8-ray on other CPUs), ours single-ray
# 4-wide, ours binary. Each line is the best of 5 passes.
set -euo pipefail
ROOT="$(cd "$(dirname "$0")/../.." && pwd)"
OUT="${1:-/tmp/viewmap-embree}"
ROUNDS="${2:-3}"
THREADS="${RAYON_NUM_THREADS:-$(nproc)}"
mkdir -p "$OUT"
cc -O3 -march=native -fopenmp "$ROOT/tools/embree/embree_trace.c" -lembree3 -o "$OUT/embree_trace"
cd "$ROOT"
cargo bench --bench tracer_rays --no-run >/dev/null 2>&1
BENCH="$(cargo bench --bench tracer_rays --no-run --message-format=json 2>/dev/null \
  | sed -n 's/.*"executable":"\([^"]*tracer_rays[^"]*\)".*/\1/p' | tail -1)"
for sub in 0 2; do
  DIR="$OUT/subdivide-$sub"
  "$BENCH" dump "$DIR" --subdivide "$sub"
  for _ in $(seq "$ROUNDS"); do
    OMP_NUM_THREADS="$THREADS" "$OUT/embree_trace" "$DIR" single
    OMP_NUM_THREADS="$THREADS" "$OUT/embree_trace" "$DIR" packet16
    RAYON_NUM_THREADS="$THREADS" "$BENCH" trace "$DIR" --subdivide "$sub"
    RAYON_NUM_THREADS="$THREADS" "$BENCH" trace "$DIR" --subdivide "$sub" --sixteen
    RAYON_NUM_THREADS="$THREADS" "$BENCH" trace "$DIR" --subdivide "$sub" --wide
    RAYON_NUM_THREADS="$THREADS" "$BENCH" trace "$DIR" --subdivide "$sub" --binary
  done
done
