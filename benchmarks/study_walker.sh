#!/usr/bin/env bash
# The walker study (issue 15): train sweeps/study_walker.toml, then sweeps/study_walker_sb3.toml,
# from a frozen copy of one commit, so that later edits of the working tree (the package is
# installed editable) never reach running jobs. Rerunning it resumes: finished runs are skipped,
# interrupted ones continue from their checkpoints. Then it writes both sweeps' reports.
#
#   bash benchmarks/study_walker.sh [OUT] [COMMIT]      # default: ~/terl-study, HEAD
#
# The runs go to OUT/walker and OUT/walker-sb3, two at a time, one torch thread each, at nice 19.
set -euo pipefail
out=${1:-$HOME/terl-study}
commit=${2:-HEAD}
repo=$(git -C "$(dirname "$0")" rev-parse --show-toplevel)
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

terl sweep run sweeps/study_walker.toml --output-dir "$out/walker" \
  --scripts-dir "$code/cleanrl_scripts" --jobs 2 --no-progress
terl sweep run sweeps/study_walker_sb3.toml --output-dir "$out/walker-sb3" \
  --scripts-dir "$code/examples" --jobs 2 --no-progress
terl sweep report sweeps/study_walker.toml --output-dir "$out/walker" --jobs 2 --no-progress
terl sweep report sweeps/study_walker_sb3.toml --output-dir "$out/walker-sb3" --jobs 2 --no-progress
