#!/usr/bin/env bash
# Background study queue: runs each line of JOBS ("name|preset|overrides"; overrides are
# KEY=VALUE words passed as --set, words starting with -- are passed as options) with the
# code of an exported commit, on 2 ranks, checkpointing every 10 minutes; a run with
# checkpoints (or a fill.json) continues with --restart, a finished one is skipped.
#   git archive COMMIT | tar -x -C CODE && git rev-parse COMMIT > CODE/COMMIT
#   scripts/study_queue.sh experiments/uniaxial/study_jobs.txt CODE RUNS > queue.log 2>&1 &
# Each run directory gets log.txt (progress, /usr/bin/time -v) and queue_runs.txt (commit,
# command and exit status of every start). Continue with the same CODE: a checkpoint is only
# accepted by code that resolves the configuration the same way.
set -u
JOBS=$(realpath "$1"); CODE=$(realpath "$2"); RUNS=$(realpath -m "${3:-runs/studies}")
export OMPI_ALLOW_RUN_AS_ROOT=1 OMPI_ALLOW_RUN_AS_ROOT_CONFIRM=1 PYTHONPATH=$CODE
PY=${PY:-$(dirname "$(realpath "$0")")/../.venv/bin/python}
RANKS=${RANKS:-2}
mkdir -p "$RUNS"
while IFS='|' read -r name preset sets; do
  [[ -z $name || $name == \#* ]] && continue
  dir=$RUNS/$name
  args=()
  fillonly=0
  for s in $sets; do
    if [[ $s == --* ]]; then args+=("$s"); [[ $s == --fill-only ]] && fillonly=1; else args+=(--set "$s"); fi
  done
  if [[ -f $dir/summary.json ]] || [[ $fillonly == 1 && -f $dir/fill.json ]]; then
    echo "$(date -u +%FT%T) skip $name (done)"; continue
  fi
  args+=(--set output.checkpoint_minutes=10)
  if [[ -d $dir/checkpoints || -f $dir/fill.json ]]; then args+=(--restart "$dir"); fi
  mkdir -p "$dir"
  echo "$(date -u +%FT%T) start $name: $preset ${args[*]} (code $(cat "$CODE/COMMIT"))"
  echo "$(date -u +%FT%T) code $(cat "$CODE/COMMIT") preset $preset args ${args[*]}" >> "$dir/queue_runs.txt"
  ( cd "$CODE" && /usr/bin/time -v nice -n 5 mpirun -n "$RANKS" --oversubscribe "$PY" -m pardem.cli run "$preset" \
      --out "$dir" "${args[@]}" < /dev/null ) >> "$dir/log.txt" 2>&1
  rc=$?
  echo "$(date -u +%FT%T) end $name rc=$rc"
  echo "$(date -u +%FT%T) rc=$rc" >> "$dir/queue_runs.txt"
done < "$JOBS"
echo "$(date -u +%FT%T) queue finished"
