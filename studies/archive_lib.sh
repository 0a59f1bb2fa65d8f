# The studies' archives, shared by studies/*/run.sh (sourced): finished runs kept in the
# repository and brought back into an output folder, and the frozen copy (git archive) of the
# commit that trains a study.
#
# An archive folder holds one folder per finished run (its policy, final evaluation trajectories,
# summary and TensorBoard log; not its checkpoint, which holds the replay buffer) and logs/ with
# their training logs, this machine's folders written as OUT, REPO and ~. A run is copied beside
# its place, then renamed, so that an interrupted copy is never taken for a finished run.
#
# The sourcing script sets repo (the repository's root). This file only defines functions: a
# script that sources it before it runs anything has read them all, as it has read itself, so
# editing either while a study runs cannot change what the running study does next.

# archive_sweep OUT SWEEP ARCHIVE [SKIP] [SHOWN]: copy SWEEP's finished runs (OUT/SWEEP/runs/*)
# that neither ARCHIVE nor SKIP holds into ARCHIVE, not the checkpoints nor SB3's own sac.zip (the
# analysis reads model.pt), with their training logs, this machine's folders scrubbed. Prints
# "archived SHOWN<run> (<size>)" for each.
archive_sweep() {
  local out=$1 sweep=$2 into=$3 skip=${4:-/nonexistent} shown=${5:-} run name
  for run in "$out/$sweep/runs"/*/; do
    [ -d "$run" ] || continue
    name=$(basename "$run")
    [ -f "$run/summary.json" ] || continue
    [ -f "$into/$name/summary.json" ] || [ -f "$skip/$name/summary.json" ] && continue
    mkdir -p "$into/$name.partial" "$into/logs"
    find "$run" -maxdepth 1 -type f ! -name checkpoint.pt ! -name .lock ! -name sac.zip \
      -exec cp -p {} "$into/$name.partial/" \;
    cp -p "$out/$sweep/logs/$name.log" "$into/logs/"
    # No path of this machine goes into the repository.
    python "$repo/studies/scrub_paths.py" --replace "$out=OUT" --replace "$repo=REPO" \
      --replace "$HOME=~" "$into/$name.partial"/* "$into/logs/$name.log"
    rm -rf "${into:?}/$name"
    mv "$into/$name.partial" "$into/$name"
    echo "archived $shown$name ($(du -sh "$into/$name" | cut -f1))"
  done
}

# restore_run RUN LOGS OUT SWEEP [NOTE]: copy an archived run (and its log from LOGS) into
# OUT/SWEEP unless a finished copy is there, where the sweep skips it as finished. Prints
# "restored SWEEP/<run>NOTE".
restore_run() {
  local from=$1 logs=$2 out=$3 sweep=$4 note=${5:-} name target
  name=$(basename "$from")
  target="$out/$sweep/runs/$name"
  [ -f "$from/summary.json" ] && [ ! -f "$target/summary.json" ] || return 0
  rm -rf "$target"
  mkdir -p "$target" "$out/$sweep/logs"
  cp -pR "$from/." "$target/"
  [ -f "$out/$sweep/logs/$name.log" ] || cp -p "$logs/$name.log" "$out/$sweep/logs/"
  echo "restored $sweep/$name$note"
}

# restore_sweep ARCHIVE OUT SWEEP [NOTE]: restore_run every run ARCHIVE holds (not logs/, not an
# interrupted copy).
restore_sweep() {
  local archive=$1 out=$2 sweep=$3 note=${4:-} run
  for run in "$archive"/*/; do
    [ -d "$run" ] && [ "$(basename "$run")" != logs ] && [[ "$run" != *.partial/ ]] || continue
    restore_run "${run%/}" "$archive/logs" "$out" "$sweep" "$note"
  done
}

# frozen_code OUT COMMIT: a git archive of COMMIT in OUT/code-<sha> (made once), its path printed.
frozen_code() {
  local sha code
  sha=$(git -C "$repo" rev-parse --short "$2") || return
  code="$1/code-$sha"
  if [ ! -d "$code" ]; then
    mkdir -p "$code.partial"
    git -C "$repo" archive "$sha" | tar -x -C "$code.partial" || return
    mv "$code.partial" "$code"
  fi
  echo "$code"
}
