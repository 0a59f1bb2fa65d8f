#!/usr/bin/env bash
# The analysis chain on finished runs: robustness, compressibility, figures, tables, a gait video.
#   bash benchmarks/analysis_chain.sh RUNS_DIR OUT_DIR [EPISODES] [MAX_EPISODE_STEPS]
# RUNS_DIR holds run folders of the scripts (e.g. from benchmarks/bench_learning.py); OUT_DIR gets
# robustness.csv, compression.csv, tables.md, the figures (PNG + SVG), gait videos and a filmstrip.
set -euo pipefail
runs=$1
out=$2
episodes=${3:-30}
# Shorter episodes (and videos) for a quick check of the chain; by default the tasks' own.
short=()
video_steps=500
if [ -n "${4:-}" ]; then
  short=(--max-episode-steps "$4")
  video_steps=$4
fi
mkdir -p "$out"

terl evaluate "$runs" -o "$out/robustness.csv" --episodes "$episodes" --no-progress "${short[@]}"
terl compress "$runs" -o "$out/compression.csv"
terl plot learning "$runs" -o "$out/learning_curves"
terl plot robustness "$out/robustness.csv" -o "$out/robustness"
terl plot actions "$runs" -o "$out/action_trajectories"
terl plot compression "$out/compression.csv" -o "$out/compression"
terl tables --runs "$runs" --robustness "$out/robustness.csv" \
  --compression "$out/compression.csv" -o "$out/tables.md"
# MP4s of every seed-1 run into OUT_DIR/videos/ (not for git), and one filmstrip of their gaits.
terl video "$runs"/*__seed1 -o "$out/videos" --format mp4 --filmstrip "$out/gait_filmstrip.png" \
  --steps "$video_steps"
