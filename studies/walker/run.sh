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
# The script is functions, then one line that runs main: bash has read the whole file before it
# runs anything, so editing the file while a study runs (hours) cannot change what it does next.
STUDY_COMMIT=fa177b5
repo=$(git -C "$(dirname "$0")" rev-parse --show-toplevel)
archive=${STUDY_ARCHIVE:-$repo/studies/walker/archive}
sweeps=(walker walker-sb3)

archive_finished_runs() {
  local out=$1 sweep run name
  for sweep in "${sweeps[@]}"; do
    for run in "$out/$sweep"/runs/*/; do
      name=$(basename "$run")
      [ -f "$run/summary.json" ] && [ ! -f "$archive/$sweep/$name/summary.json" ] || continue
      # Copied beside, then renamed: an interrupted copy is never taken for a finished run.
      mkdir -p "$archive/$sweep/$name.partial" "$archive/$sweep/logs"
      # Not the checkpoints (replay buffers; SB3's in a folder) nor SB3's own model, sac.zip:
      # the analysis reads model.pt.
      find "$run" -maxdepth 1 -type f ! -name checkpoint.pt ! -name .lock ! -name sac.zip \
        -exec cp -p {} "$archive/$sweep/$name.partial/" \;
      cp -p "$out/$sweep/logs/$name.log" "$archive/$sweep/logs/"
      # No path of this machine goes into the repository.
      python "$repo/studies/scrub_paths.py" --replace "$out=OUT" --replace "$repo=REPO" \
        --replace "$HOME=~" "$archive/$sweep/$name.partial"/* "$archive/$sweep/logs/$name.log"
      rm -rf "${archive:?}/$sweep/$name"
      mv "$archive/$sweep/$name.partial" "$archive/$sweep/$name"
      echo "archived $sweep/$name ($(du -sh "$archive/$sweep/$name" | cut -f1))"
    done
  done
}

restore_archived_runs() {
  local out=$1 sweep run name target
  for sweep in "${sweeps[@]}"; do
    for run in "$archive/$sweep"/*/; do
      name=$(basename "$run")
      [ -d "$run" ] && [ "$name" != logs ] && [[ "$name" != *.partial ]] || continue
      target="$out/$sweep/runs/$name"
      [ -f "$target/summary.json" ] && continue
      rm -rf "$target"
      mkdir -p "$target" "$out/$sweep/logs"
      cp -pR "$run". "$target/"
      [ -f "$out/$sweep/logs/$name.log" ] || cp -p "$archive/$sweep/logs/$name.log" "$out/$sweep/logs/"
      echo "restored $sweep/$name from the archive"
    done
  done
}

# The claims' comparisons are analysis, not training: the repository's code computes them.
claims() {
  PYTHONPATH="$repo" python "$repo/studies/walker/claims.py" "$1" -o "$1/claims.md"
}

train_and_report() {
  local out=$1 commit=$2 sha code walker_report
  restore_archived_runs "$out"
  sha=$(git -C "$repo" rev-parse --short "$commit")
  code="$out/code-$sha"
  if [ ! -d "$code" ]; then
    mkdir -p "$code.partial"
    git -C "$repo" archive "$sha" | tar -x -C "$code.partial"
    mv "$code.partial" "$code"
  fi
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
