#!/usr/bin/env bash
# The confirmatory walker study (issue 24; docs/results/study_walker_confirm.md, where its
# hypotheses, tests and levels were fixed before any of its new runs finished).
#
#   bash studies/walker_confirm/run.sh train [OUT]     # restore, then train what is missing
#   bash studies/walker_confirm/run.sh archive [OUT]   # keep OUT's finished work in the repository
#   bash studies/walker_confirm/run.sh restore [OUT]   # copy the archived work OUT lacks into it
#   bash studies/walker_confirm/run.sh levels [OUT]    # choose the study's levels from SAC alone
#   bash studies/walker_confirm/run.sh evaluate [OUT]  # the protocol on every policy (resumable)
#   bash studies/walker_confirm/run.sh analyze [OUT]   # H1-H3 (primary.md), then exploratory/
#   bash studies/walker_confirm/run.sh publish [OUT]   # analyze's files onto the results page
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
# machine's folders written as OUT, REPO, ~; studies/walker_confirm/evaluation/ the evaluation's
# CSVs as far as they go, so that an evaluation resumes from any machine too.
# CONFIRM_ARCHIVE, CONFIRM_SB3_ARCHIVE, CONFIRM_EVALUATION_ARCHIVE and FIRST_STUDY_ARCHIVE name
# other archive folders, CONFIRM_RESULTS another folder for `publish` (the tests use them).
set -euo pipefail
# Functions (its own and studies/archive_lib.sh's), then one line that runs main: bash has read
# them all before it runs anything, so editing the files while a study trains (hours) cannot
# change what the running study does next.
STUDY_COMMIT=fa177b5
# The wrapper arm (SB3) is trained by the commit whose examples/sb3_study.py keeps the wrapper's
# final model (terl_model.pt); sweeps/study_walker_confirm_sb3.toml says why.
SB3_COMMIT=847b821
# The evaluation's code: the first commit whose `terl evaluate` has --jobs, frozen like the
# training code, so that an evaluation spread over several sittings is done by one code.
EVAL_COMMIT=897f9b9
# Worker processes of `terl evaluate` (the rows are the same for any number).
EVAL_JOBS=${CONFIRM_EVAL_JOBS:-2}
repo=$(git -C "$(dirname "$0")" rev-parse --show-toplevel)
# archive_sweep, restore_run, restore_sweep, frozen_code.
. "$repo/studies/archive_lib.sh"
archive=${CONFIRM_ARCHIVE:-$repo/studies/walker_confirm/archive}
sb3_archive=${CONFIRM_SB3_ARCHIVE:-$repo/studies/walker_confirm/archive_sb3}
first_archive=${FIRST_STUDY_ARCHIVE:-$repo/studies/walker/archive/walker}
# The evaluation's files (their CSVs hold run names, no paths).
evaluation_archive=${CONFIRM_EVALUATION_ARCHIVE:-$repo/studies/walker_confirm/evaluation}
# The results page's copy of analyze's tables and figures.
results_folder=${CONFIRM_RESULTS:-$repo/docs/results/study_walker_confirm}
arms=(sac sac_terl sac_terl_alpha0)
first_seeds=(1 2 3)

archive_finished_work() {
  archive_sweep "$1" walker-confirm "$archive" "$first_archive"
  archive_sweep "$1" walker-confirm-sb3 "$sb3_archive"
  archive_evaluation "$1/evaluation"
}

# lines FILE: its number of lines, 0 if it does not exist.
lines() {
  if [ -f "$1" ]; then wc -l <"$1"; else echo 0; fi
}

# copy_files FROM TO NAME...: copy each NAME that FROM has into TO, each in one rename.
copy_files() {
  local from=$1 to=$2 name
  shift 2
  mkdir -p "$to"
  for name in "$@"; do
    [ -f "$from/$name" ] || continue
    cp -p "$from/$name" "$to/$name.partial"
    mv "$to/$name.partial" "$to/$name"
  done
}

# The evaluation's CSVs that are written whole once their command ends (robustness.csv, by
# contrast, grows block by block).
whole_csvs=(compression.csv smoothness.csv predictability.csv predictability_sb3.csv)

# archive_evaluation FOLDER: keep the evaluation if it has got further than the archive (more
# episode rows; a CSV caught while a block is appended may end in a torn line, which `terl
# evaluate` drops, evaluating that block again), and each whole CSV once it is written.
archive_evaluation() {
  local folder=$1 name
  if [ "$(lines "$folder/robustness.csv")" -gt "$(lines "$evaluation_archive/robustness.csv")" ]
  then
    copy_files "$folder" "$evaluation_archive" commit.txt robustness.csv \
      robustness.csv.settings.json
    echo "archived evaluation/robustness.csv ($(lines "$folder/robustness.csv") lines)"
  fi
  for name in "${whole_csvs[@]}"; do
    if [ -f "$folder/$name" ] && ! cmp -s "$folder/$name" "$evaluation_archive/$name"; then
      copy_files "$folder" "$evaluation_archive" "$name"
      echo "archived evaluation/$name"
    fi
  done
}

# restore_evaluation FOLDER: bring back the archived evaluation where it has got further than
# FOLDER's, so that `evaluate` goes on from where the archive stands.
restore_evaluation() {
  local folder=$1 name
  if [ "$(lines "$evaluation_archive/robustness.csv")" -gt "$(lines "$folder/robustness.csv")" ]
  then
    copy_files "$evaluation_archive" "$folder" commit.txt robustness.csv \
      robustness.csv.settings.json
    echo "restored evaluation/robustness.csv ($(lines "$folder/robustness.csv") lines)"
  fi
  for name in "${whole_csvs[@]}"; do
    if [ -f "$evaluation_archive/$name" ] && [ ! -f "$folder/$name" ]; then
      copy_files "$evaluation_archive" "$folder" "$name"
      echo "restored evaluation/$name"
    fi
  done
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

restore_archived_work() {
  restore_archived_runs "$1"
  restore_evaluation "$1/evaluation"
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

# terl_with OUT COMMAND ARGS: the terl CLI of the evaluation's frozen code, at nice 19.
terl_with() {
  local code
  code=$(frozen_code "$1" "$EVAL_COMMIT")
  shift
  PYTHONPATH="$code" MUJOCO_GL="${MUJOCO_GL:-egl}" nice -n 19 \
    python -c "from terl_wrappers.cli import main; raise SystemExit(main())" "$@"
}

# has_run CSV RUN: whether a results CSV (its first column the run's name) has a row of RUN.
has_run() {
  [ -f "$1" ] &&
    awk -F, -v run="$(basename "$2")" '$1 == run { found = 1; exit } END { exit !found }' "$1"
}

# add_runs OUT CSV COMMAND [OPTION...] -- RUN...: the frozen `terl COMMAND` on the runs that
# CSV has no row of, their rows added to it. Rows once written are kept: a policy rolled out on
# another machine gives other trajectories (the study page's check), so computing them again
# there would change data already analysed.
add_runs() {
  local out=$1 csv=$2 command=$3 options=() missing=() run
  shift 3
  while [ "$1" != -- ]; do
    options+=("$1")
    shift
  done
  shift
  for run in "$@"; do
    has_run "$csv" "$run" || missing+=("$run")
  done
  [ ${#missing[@]} -gt 0 ] || return 0
  terl_with "$out" "$command" "${missing[@]}" "${options[@]}" -o "$csv.new"
  if [ -f "$csv" ]; then
    { cat "$csv"; tail -n +2 "$csv.new"; } >"$csv.partial"
    mv "$csv.partial" "$csv"
    rm "$csv.new"
  else
    mv "$csv.new" "$csv"
  fi
}

# score_family OUT CSV RUN...: bits per step under one predictor shared by RUN..., computed
# again only when the family's runs differ from the CSV's (a predictor trained on other runs is
# another predictor).
score_family() {
  local out=$1 csv=$2 wanted scored=""
  shift 2
  wanted=$(for run in "$@"; do basename "$run"; done | sort)
  if [ -f "$csv" ]; then scored=$(tail -n +2 "$csv" | cut -d, -f1 | sort); fi
  [ "$wanted" != "$scored" ] || return 0
  terl_with "$out" predictability "$@" --seed 0 -o "$csv"
}

# The protocol (docs/results/study_walker_confirm.md, "The evaluation"): every trained policy
# at the study levels (studies/walker_confirm/levels/levels.json) and the paper's, 30 episodes
# each, reset seeds 0-29; 30 rolled-out trajectories for bzip2. Resumable: terl evaluate keeps
# what it has and evaluates the missing blocks, and a run that finished training since is
# evaluated when `evaluate` runs again (it may run while `train` does). Archive as it goes:
# `archive` keeps the CSVs as far as they are.
evaluate() {
  local out=$1 folder=$1/evaluation script_runs=() sb3_runs=() runs run
  mkdir -p "$folder"
  # One evaluation at a time: two would append the same blocks to one CSV.
  exec 9>"$folder/.evaluate.lock"
  if ! flock -n 9; then
    echo "run.sh evaluate: another evaluation of $folder is running; let it finish or stop it" >&2
    return 1
  fi
  restore_archived_work "$out" >/dev/null
  git -C "$repo" rev-parse "$EVAL_COMMIT" >"$folder/commit.txt"
  # The finished runs: the three main arms, the strong arm and (exploratory) the SB3 arm.
  for run in "$out"/walker-confirm/runs/*/ "$first_archive"/walker-walk__sac_terl_strong__seed*/; do
    [ -f "$run/summary.json" ] && script_runs+=("$run")
  done
  for run in "$out"/walker-confirm-sb3/runs/*/; do
    [ -f "$run/summary.json" ] && sb3_runs+=("$run")
  done
  runs=("${script_runs[@]}" "${sb3_runs[@]}")
  terl_with "$out" evaluate "${runs[@]}" \
    --mass-scales 0.2 0.46 0.5 0.75 1.25 1.3 1.5 1.8 \
    --action-sigmas 0.05 0.1 0.15 0.2 0.25 0.3 0.52 0.72 0.96 \
    --obs-sigmas 0.02 0.04 0.06 0.08 0.1 0.27 0.37 0.49 \
    --episodes 30 --seed 0 --no-progress --jobs "$EVAL_JOBS" -o "$folder/robustness.csv"
  add_runs "$out" "$folder/compression.csv" compress --rollout-episodes 30 --seed 0 \
    --decimals 1 --algorithm bzip2 -- "${runs[@]}"
  # Exploratory, added after the primary results were seen: the actions of each run's final
  # training evaluation, their smoothness and their bits per step under one predictor shared
  # by the scripts' arms and another shared by the SB3 arms (the pairs compared are within a
  # family, and one arm's runs must not train the other family's predictor).
  add_runs "$out" "$folder/smoothness.csv" smoothness -- "${runs[@]}"
  score_family "$out" "$folder/predictability.csv" "${script_runs[@]}"
  if [ ${#sb3_runs[@]} -gt 0 ]; then
    score_family "$out" "$folder/predictability_sb3.csv" "${sb3_runs[@]}"
  fi
}

# H1-H3 as pre-registered (primary.md), then the exploratory comparisons, per-seed tables and
# degradation curves (exploratory/), and the check of the first study's policies against that
# study's committed returns (first_study_check.txt).
analyze() {
  local folder=$1/evaluation levels=$repo/studies/walker_confirm/levels/levels.json
  python "$repo/studies/walker_confirm/analyze.py" --robustness "$folder/robustness.csv" \
    --compression "$folder/compression.csv" --levels "$levels" -o "$folder/primary.md"
  local trajectories=()
  if [ -f "$folder/smoothness.csv" ] && [ -f "$folder/predictability.csv" ]; then
    trajectories=(--smoothness "$folder/smoothness.csv" --predictability
      "$folder/predictability.csv")
    [ -f "$folder/predictability_sb3.csv" ] && trajectories+=("$folder/predictability_sb3.csv")
  fi
  python "$repo/studies/walker_confirm/exploratory.py" --robustness "$folder/robustness.csv" \
    --compression "$folder/compression.csv" --levels "$levels" -o "$folder/exploratory" \
    "${trajectories[@]}" >/dev/null
  python "$repo/studies/walker_confirm/check_first_study.py" "$folder/robustness.csv" \
    "$repo/docs/results/study_walker/walker/robustness.csv" | tee "$folder/first_study_check.txt"
}

# Copies analyze's output into the results page's folder, all of it or nothing: a page must not
# show figures of one analysis beside tables of another.
publish() {
  local folder=$1/evaluation name
  local files=(primary.md first_study_check.txt exploratory/exploratory.md
    exploratory/degradation.{png,svg} exploratory/paper_aggregate.{png,svg})
  for name in "${files[@]}"; do
    if [ ! -f "$folder/$name" ]; then
      echo "run.sh publish: $folder/$name is missing; run \`run.sh analyze $1\` first" >&2
      return 1
    fi
  done
  mkdir -p "$results_folder"
  for name in "${files[@]}"; do
    cp "$folder/$name" "$results_folder/"
    echo "published $(basename "$name")"
  done
}

main() {
  local out=${2:-$HOME/terl-study}
  case "${1:-}" in
    train) train "$out" ;;
    archive) archive_finished_work "$out" ;;
    restore) restore_archived_work "$out" ;;
    levels) levels "$out" ;;
    evaluate) evaluate "$out" ;;
    analyze) analyze "$out" ;;
    publish) publish "$out" ;;
    *)
      echo "usage: bash $0 {train|archive|restore|levels|evaluate|analyze|publish} [OUT]" >&2
      exit 2
      ;;
  esac
}

main "$@"; exit
