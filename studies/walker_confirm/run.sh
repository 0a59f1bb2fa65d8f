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
# OUT defaults to ~/terl-study. The scripts' runs go to OUT/walker-confirm, two at a time, one
# torch thread each, at nice 19, trained by a frozen copy (git archive) of the first study's
# commit fa177b5, so that later edits of the working tree never reach running jobs and seeds 1-3
# of the first study (studies/walker/archive/walker/) are seeds of this one. Then the
# wrapper arm on SB3 (OUT/walker-confirm-sb3, commit 847b821). Rerunning `train` resumes:
# finished runs are skipped, interrupted ones continue from their checkpoints.
#
# Archive: studies/walker_confirm/archive/RUN/ (archive_sb3/ for the SB3 arm) holds each new
# finished run (policy, final evaluation trajectories, summary, TensorBoard log; not the
# checkpoint, which holds the replay buffer), logs/ beside them its training log, with this
# machine's folders written as OUT, REPO, ~. CONFIRM_ARCHIVE, CONFIRM_SB3_ARCHIVE and
# FIRST_STUDY_ARCHIVE name other archive folders (the tests use them).
set -euo pipefail
# Functions (its own and studies/archive_lib.sh's), then one line that runs main: bash has read
# them all before it runs anything, so editing the files while a study trains (hours) cannot
# change what the running study does next.
STUDY_COMMIT=fa177b5
# The wrapper arm (SB3) is trained by the commit whose examples/sb3_study.py keeps the wrapper's
# final model (terl_model.pt); sweeps/study_walker_confirm_sb3.toml says why.
SB3_COMMIT=847b821
repo=$(git -C "$(dirname "$0")" rev-parse --show-toplevel)
# archive_sweep, restore_run, restore_sweep, frozen_code.
. "$repo/studies/archive_lib.sh"
archive=${CONFIRM_ARCHIVE:-$repo/studies/walker_confirm/archive}
sb3_archive=${CONFIRM_SB3_ARCHIVE:-$repo/studies/walker_confirm/archive_sb3}
first_archive=${FIRST_STUDY_ARCHIVE:-$repo/studies/walker/archive/walker}
arms=(sac sac_terl sac_terl_alpha0)
first_seeds=(1 2 3)

archive_finished_runs() {
  archive_sweep "$1" walker-confirm "$archive" "$first_archive"
  archive_sweep "$1" walker-confirm-sb3 "$sb3_archive"
}

restore_archived_runs() {
  local out=$1 arm seed
  # The first study's seeds 1-3 of the three arms, then this study's own archives.
  for arm in "${arms[@]}"; do
    for seed in "${first_seeds[@]}"; do
      restore_run "$first_archive/walker-walk__${arm}__seed$seed" "$first_archive/logs" "$out" \
        walker-confirm
    done
  done
  restore_sweep "$archive" "$out" walker-confirm
  restore_sweep "$sb3_archive" "$out" walker-confirm-sb3
}

# sweep_with OUT COMMIT SWEEP_FILE SWEEP SCRIPTS: train a sweep with COMMIT's code. The sweep
# file is copied once, so that an edit in the repository cannot reach a running study.
sweep_with() {
  local out=$1 code file
  code=$(frozen_code "$out" "$2")
  file="$out/$(basename "$3")"
  [ -f "$file" ] || cp "$3" "$file"
  (
    cd "$code"
    export PYTHONPATH="$code" MUJOCO_GL="${MUJOCO_GL:-egl}"
    nice -n 19 python -c "from terl_wrappers.cli import main; raise SystemExit(main())" \
      sweep run "$file" --output-dir "$out/$4" --scripts-dir "$code/$5" --jobs 2 --no-progress
  )
}

train() {
  restore_archived_runs "$1"
  sweep_with "$1" "$STUDY_COMMIT" "$repo/sweeps/study_walker_confirm.toml" walker-confirm \
    cleanrl_scripts
  sweep_with "$1" "$SB3_COMMIT" "$repo/sweeps/study_walker_confirm_sb3.toml" walker-confirm-sb3 \
    examples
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
  local out=$1 folder=$1/evaluation runs run
  restore_archived_runs "$out" >/dev/null
  mkdir -p "$folder"
  git -C "$repo" rev-parse HEAD >"$folder/commit.txt"
  runs=("$out"/walker-confirm/runs/*/ "$first_archive"/walker-walk__sac_terl_strong__seed*/)
  # The SB3 arm, once trained (exploratory).
  for run in "$out"/walker-confirm-sb3/runs/*/; do
    [ -f "$run/summary.json" ] && runs+=("$run")
  done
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
