#!/usr/bin/env bash
# The walker study (issue 15): train and report sweeps/study_walker.toml, then
# sweeps/study_walker_sb3.toml, from a frozen copy of one commit, so that later edits of the
# working tree (the package is installed editable) never reach running jobs. Rerunning it
# resumes: finished runs are skipped, interrupted ones continue from their checkpoints. Then it
# writes the claims' tables (studies/walker/claims.py) into OUT/claims.md.
#
#   bash studies/walker/run.sh [OUT] [COMMIT]   # restore, train, report (OUT: ~/terl-study)
#   bash studies/walker/run.sh --archive [OUT]  # keep OUT's finished runs in the repository
#   bash studies/walker/run.sh --restore [OUT]  # copy the archived runs OUT lacks into it
#
# The runs go to OUT/walker and OUT/walker-sb3, two at a time, one torch thread each, at nice 19.
#
# The study takes longer than one sitting, and OUT may not outlive the machine. So finished runs
# are archived in the repository (studies/walker/archive/SWEEP/RUN/: the run's policy,
# final evaluation trajectories, summary and TensorBoard log, not its checkpoint; SWEEP/logs/:
# its training log; this machine's folders in them written as OUT, REPO and ~), and a start
# first copies the archived runs that OUT lacks back into it, where the sweeps skip them as
# finished. STUDY_ARCHIVE names another archive folder.
# Every run of the study is trained by the code of one commit, STUDY_COMMIT, unless COMMIT says
# otherwise: runs trained by other code would not compare.
set -euo pipefail
# The script is functions (its own and studies/archive_lib.sh's), then one line that runs main:
# bash has read them all before it runs anything, so editing the files while a study runs (hours)
# cannot change what it does next.
STUDY_COMMIT=fa177b5
repo=$(git -C "$(dirname "$0")" rev-parse --show-toplevel)
# archive_sweep, restore_sweep, frozen_code.
. "$repo/studies/archive_lib.sh"
archive=${STUDY_ARCHIVE:-$repo/studies/walker/archive}
sweeps=(walker walker-sb3)

archive_finished_runs() {
  local sweep
  for sweep in "${sweeps[@]}"; do
    archive_sweep "$1" "$sweep" "$archive/$sweep" "" "$sweep/"
  done
}

restore_archived_runs() {
  local sweep
  for sweep in "${sweeps[@]}"; do
    restore_sweep "$archive/$sweep" "$1" "$sweep" " from the archive"
  done
}

# The claims' comparisons are analysis, not training: the repository's code computes them.
claims() {
  PYTHONPATH="$repo" python "$repo/studies/walker/claims.py" "$1" -o "$1/claims.md"
}

train_and_report() {
  local out=$1 commit=$2 code walker_report
  restore_archived_runs "$out"
  code=$(frozen_code "$out" "$commit")
  cd "$code"
  export PYTHONPATH="$code" MUJOCO_GL="${MUJOCO_GL:-egl}"
  terl() { nice -n 19 python -c "from terl_wrappers.cli import main; raise SystemExit(main())" "$@"; }

  # Each sweep's report as soon as it is trained: the scripts' arms answer claims (a)-(d).
  # The walker report evaluates while the SB3 sweep trains, so that no core waits for the other.
  terl sweep run sweeps/study_walker.toml --output-dir "$out/walker" \
    --scripts-dir "$code/cleanrl_scripts" --jobs 2 --no-progress
  { terl sweep report sweeps/study_walker.toml --output-dir "$out/walker" --jobs 2 --no-progress \
    && claims "$out"; } &
  walker_report=$!
  terl sweep run sweeps/study_walker_sb3.toml --output-dir "$out/walker-sb3" \
    --scripts-dir "$code/examples" --jobs 2 --no-progress
  wait "$walker_report"
  terl sweep report sweeps/study_walker_sb3.toml --output-dir "$out/walker-sb3" --jobs 2 --no-progress
  claims "$out"
}

main() {
  case "${1:-}" in
    --archive) archive_finished_runs "${2:-$HOME/terl-study}" ;;
    --restore) restore_archived_runs "${2:-$HOME/terl-study}" ;;
    *) train_and_report "${1:-$HOME/terl-study}" "${2:-$STUDY_COMMIT}" ;;
  esac
}

main "$@"; exit
