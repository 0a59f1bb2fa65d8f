#!/usr/bin/env bash
# The confirmatory walker study (issue 24; docs/results/study_walker_confirm.md, where its
# hypotheses, tests and levels were fixed before any of its new runs finished).
#
#   bash studies/walker_confirm/run.sh train [OUT]     # restore, then train what is missing
#   bash studies/walker_confirm/run.sh archive [OUT]   # keep OUT's finished runs in the repository
#   bash studies/walker_confirm/run.sh restore [OUT]   # copy the archived runs OUT lacks into it
#   bash studies/walker_confirm/run.sh levels [OUT]    # choose the study's levels from SAC alone
#   bash studies/walker_confirm/run.sh evaluate [OUT]  # the protocol on every policy (resumable)
#   bash studies/walker_confirm/run.sh analyze [OUT]   # H1-H3 (primary.md) from the evaluation
#
# OUT defaults to ~/terl-study. The runs go to OUT/walker-confirm, two at a time, one torch
# thread each, at nice 19, trained by a frozen copy (git archive) of the first study's commit
# fa177b5, so that later edits of the working tree never reach running jobs and seeds 1-3 of
# the first study (benchmarks/results/study_walker/walker/) are seeds of this one. Rerunning
# `train` resumes: finished runs are skipped, interrupted ones continue from their checkpoints.
#
# Archive: studies/walker_confirm/archive/RUN/ holds each new finished run (policy, final
# evaluation trajectories, summary, TensorBoard log; not the checkpoint, which holds the replay
# buffer), archive/logs/ its training log, with this machine's folders written as OUT, REPO, ~.
# CONFIRM_ARCHIVE and FIRST_STUDY_ARCHIVE name other archive folders (the tests use them).
set -euo pipefail
# Functions, then one line that runs main: bash reads the whole file before it runs anything, so
# editing it while a study trains (hours) cannot change what the running study does next.
STUDY_COMMIT=fa177b5
repo=$(git -C "$(dirname "$0")" rev-parse --show-toplevel)
archive=${CONFIRM_ARCHIVE:-$repo/studies/walker_confirm/archive}
first_archive=${FIRST_STUDY_ARCHIVE:-$repo/benchmarks/results/study_walker/walker}
sweep_file=$repo/sweeps/study_walker_confirm.toml
arms=(sac sac_terl sac_terl_alpha0)
first_seeds=(1 2 3)

archive_finished_runs() {
  local out=$1 run name
  for run in "$out/walker-confirm/runs"/*/; do
    [ -d "$run" ] || continue
    name=$(basename "$run")
    [ -f "$run/summary.json" ] || continue
    [ -f "$archive/$name/summary.json" ] || [ -f "$first_archive/$name/summary.json" ] && continue
    # Copied beside, then renamed: an interrupted copy is never taken for a finished run.
    mkdir -p "$archive/$name.partial" "$archive/logs"
    find "$run" -maxdepth 1 -type f ! -name checkpoint.pt ! -name .lock \
      -exec cp -p {} "$archive/$name.partial/" \;
    cp -p "$out/walker-confirm/logs/$name.log" "$archive/logs/"
    # No path of this machine goes into the repository.
    python "$repo/benchmarks/scrub_paths.py" --replace "$out=OUT" --replace "$repo=REPO" \
      --replace "$HOME=~" "$archive/$name.partial"/* "$archive/logs/$name.log"
    rm -rf "${archive:?}/$name"
    mv "$archive/$name.partial" "$archive/$name"
    echo "archived $name ($(du -sh "$archive/$name" | cut -f1))"
  done
}

restore_run() {
  local from=$1 logs=$2 out=$3 name target
  name=$(basename "$from")
  target="$out/walker-confirm/runs/$name"
  [ -f "$from/summary.json" ] && [ ! -f "$target/summary.json" ] || return 0
  rm -rf "$target"
  mkdir -p "$target" "$out/walker-confirm/logs"
  cp -pR "$from/." "$target/"
  [ -f "$out/walker-confirm/logs/$name.log" ] || cp -p "$logs/$name.log" "$out/walker-confirm/logs/"
  echo "restored $name"
}

restore_archived_runs() {
  local out=$1 arm seed run
  # The first study's seeds 1-3 of the three arms, then this study's own archive.
  for arm in "${arms[@]}"; do
    for seed in "${first_seeds[@]}"; do
      restore_run "$first_archive/walker-walk__${arm}__seed$seed" "$first_archive/logs" "$out"
    done
  done
  for run in "$archive"/*/; do
    [ -d "$run" ] && [ "$(basename "$run")" != logs ] && [[ "$run" != *.partial/ ]] || continue
    restore_run "${run%/}" "$archive/logs" "$out"
  done
}

train() {
  local out=$1 sha code
  restore_archived_runs "$out"
  sha=$(git -C "$repo" rev-parse --short "$STUDY_COMMIT")
  code="$out/code-$sha"
  if [ ! -d "$code" ]; then
    mkdir -p "$code.partial"
    git -C "$repo" archive "$sha" | tar -x -C "$code.partial"
    mv "$code.partial" "$code"
  fi
  # The sweep file is copied once, so that an edit in the repository cannot reach this study.
  [ -f "$out/study_walker_confirm.toml" ] || cp "$sweep_file" "$out/study_walker_confirm.toml"
  cd "$code"
  export PYTHONPATH="$code" MUJOCO_GL="${MUJOCO_GL:-egl}"
  nice -n 19 python -c "from terl_wrappers.cli import main; raise SystemExit(main())" \
    sweep run "$out/study_walker_confirm.toml" --output-dir "$out/walker-confirm" \
    --scripts-dir "$code/cleanrl_scripts" --jobs 2 --no-progress
}

# The pre-registered search: the first study's SAC seeds 1-3 at the search grids, 10 episodes
# each, evaluated by the repository's code; then the rule of levels.py. Resumable.
levels() {
  local out=$1 runs=$1/walker-confirm/runs folder=$1/levels
  restore_archived_runs "$out" >/dev/null
  mkdir -p "$folder"
  git -C "$repo" rev-parse HEAD >"$folder/commit.txt"
  MUJOCO_GL="${MUJOCO_GL:-egl}" nice -n 19 terl evaluate "$runs"/walker-walk__sac__seed{1,2,3} \
    --mass-scales 0.9 0.8 0.7 0.6 0.5 0.4 0.3 0.2 1.25 1.5 1.75 2 2.5 3 4 \
    --action-sigmas 0.3 0.5 0.75 1 1.5 2 3 --obs-sigmas 0.1 0.2 0.3 0.4 0.6 0.8 1 1.5 \
    --episodes 10 --seed 0 --no-progress -o "$folder/search.csv"
  python "$repo/studies/walker_confirm/levels.py" "$folder/search.csv" -o "$folder/levels.md" \
    --json "$folder/levels.json"
}

# The protocol (docs/results/study_walker_confirm.md, "The evaluation"): every policy at the
# study levels (studies/walker_confirm/levels/levels.json) and the paper's, 30 episodes each,
# reset seeds 0-29; 30 rolled-out trajectories for bzip2. Resumable: terl evaluate keeps what
# it has and evaluates the missing blocks.
evaluate() {
  local out=$1 folder=$1/evaluation runs
  restore_archived_runs "$out" >/dev/null
  mkdir -p "$folder"
  git -C "$repo" rev-parse HEAD >"$folder/commit.txt"
  runs=("$out"/walker-confirm/runs/*/ "$first_archive"/walker-walk__sac_terl_strong__seed*/)
  MUJOCO_GL="${MUJOCO_GL:-egl}" nice -n 19 terl evaluate "${runs[@]}" \
    --mass-scales 0.2 0.46 0.5 0.75 1.25 1.3 1.5 1.8 \
    --action-sigmas 0.05 0.1 0.15 0.2 0.25 0.3 0.52 0.72 0.96 \
    --obs-sigmas 0.02 0.04 0.06 0.08 0.1 0.27 0.37 0.49 \
    --episodes 30 --seed 0 --no-progress -o "$folder/robustness.csv"
  MUJOCO_GL="${MUJOCO_GL:-egl}" nice -n 19 terl compress "${runs[@]}" --rollout-episodes 30 \
    --seed 0 --decimals 1 --algorithm bzip2 -o "$folder/compression.csv"
}

analyze() {
  local folder=$1/evaluation
  python "$repo/studies/walker_confirm/analyze.py" --robustness "$folder/robustness.csv" \
    --compression "$folder/compression.csv" \
    --levels "$repo/studies/walker_confirm/levels/levels.json" -o "$folder/primary.md"
}

main() {
  local out=${2:-$HOME/terl-study}
  case "${1:-}" in
    train) train "$out" ;;
    archive) archive_finished_runs "$out" ;;
    restore) restore_archived_runs "$out" ;;
    levels) levels "$out" ;;
    evaluate) evaluate "$out" ;;
    analyze) analyze "$out" ;;
    *) echo "usage: bash $0 {train|archive|restore|levels|evaluate|analyze} [OUT]" >&2; exit 2 ;;
  esac
}

main "$@"; exit
