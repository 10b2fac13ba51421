#!/bin/bash
# pardem: one run of any scene file, requeued from its checkpoint until it is done.
# Filled in and submitted by `pardem submit run CONFIG --profile site.toml` ({{...}} are placeholders).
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
: "${PARDEM_MAX_REQUEUES:=20}"

{{COMMON}}

pardem_setup
RUN_DIR=${PARDEM_RUN_DIR:-$SLURM_SUBMIT_DIR/runs/$SLURM_JOB_NAME/$SLURM_JOB_ID}
mkdir -p "$RUN_DIR"
if [ -f "$RUN_DIR/summary.json" ]; then pardem_log "$RUN_DIR already holds a finished run"; exit 0; fi
ARGS=(run "$CONFIG" --out "$RUN_DIR" "${SETS[@]}")
if ls -d "$RUN_DIR"/checkpoints/step* "$RUN_DIR"/level_*/checkpoints/step* 2>/dev/null | grep -qv '\.tmp$'; then
    ARGS+=(--restart "$RUN_DIR")          # continue from the newest complete checkpoint
fi
pardem_choose_launcher
pardem_step "$PARDEM" "${ARGS[@]}"
pardem_finish
