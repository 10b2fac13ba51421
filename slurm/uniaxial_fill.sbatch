#!/bin/bash
# pardem uniaxial flow function, job 1 of 3: fill and confined loading (one saved state per level).
# Its run directory runs/<name>/<this job id> is shared by the level array and the collect job.
# Filled in and submitted by `pardem submit uniaxial PRESET --profile site.toml`.
#SBATCH --job-name={{NAME}}
#SBATCH --partition={{PARTITION}}
#SBATCH --nodes={{NODES}}
#SBATCH --ntasks-per-node={{RANKS_PER_NODE}}
#SBATCH --time={{TIME_LIMIT}}
#SBATCH --signal=B:USR1@{{SIGNAL_SECONDS}}
#SBATCH --requeue
#SBATCH --open-mode=append
#SBATCH --output={{LOG_DIR}}/slurm-%j.out
{{SBATCH_EXTRA}}
PARDEM_MODULES=({{MODULES}})
PARDEM={{PARDEM}}
CONFIG={{CONFIG}}
SETS=({{SETS}})
# the stages checkpoint on the signal: a requeued fill continues from its checkpoint
: "${PARDEM_MAX_REQUEUES:=20}"

{{COMMON}}

pardem_setup
RUN_DIR=${PARDEM_RUN_DIR:-$SLURM_SUBMIT_DIR/runs/$SLURM_JOB_NAME/$SLURM_JOB_ID}
mkdir -p "$RUN_DIR"
if [ -f "$RUN_DIR/fill.json" ]; then pardem_log "$RUN_DIR already holds the fill"; exit 0; fi
ARGS=(run "$CONFIG" --out "$RUN_DIR" --fill-only "${SETS[@]}")
if ls -d "$RUN_DIR"/checkpoints/step* 2>/dev/null | grep -qv '\.tmp$'; then
    ARGS+=(--restart "$RUN_DIR")          # continue the interrupted fill / loading
fi
pardem_choose_launcher
pardem_step "$PARDEM" "${ARGS[@]}"
pardem_finish
