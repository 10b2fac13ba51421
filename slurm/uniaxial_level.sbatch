#!/bin/bash
# pardem uniaxial flow function, job 2 of 3: one array task per consolidation level
# (--level $SLURM_ARRAY_TASK_ID), each from the state the fill saved for it.
# Submitted with --array=0-<levels-1> --dependency=afterok:<fill> and PARDEM_RUN_DIR=<fill's run dir>.
#SBATCH --job-name={{NAME}}
#SBATCH --partition={{PARTITION}}
#SBATCH --nodes={{NODES}}
#SBATCH --ntasks-per-node={{RANKS_PER_NODE}}
#SBATCH --time={{TIME_LIMIT}}
#SBATCH --signal=B:USR1@{{SIGNAL_SECONDS}}
#SBATCH --requeue
#SBATCH --open-mode=append
#SBATCH --output={{LOG_DIR}}/slurm-%A_%a.out
{{SBATCH_EXTRA}}
PARDEM_MODULES=({{MODULES}})
PARDEM={{PARDEM}}
CONFIG={{CONFIG}}
SETS=({{SETS}})
# the stages checkpoint on the signal: a requeued level continues from its checkpoint
: "${PARDEM_MAX_REQUEUES:=20}"

{{COMMON}}

pardem_setup
: "${PARDEM_RUN_DIR:?set by pardem submit: the run directory of the fill job}"
RUN_DIR=$PARDEM_RUN_DIR
LEVEL=$SLURM_ARRAY_TASK_ID
if [ -f "$RUN_DIR/level_$LEVEL/result.json" ]; then pardem_log "level $LEVEL already done"; exit 0; fi
ARGS=(run "$CONFIG" --out "$RUN_DIR" --level "$LEVEL" "${SETS[@]}")
if ls -d "$RUN_DIR/level_$LEVEL"/checkpoints/step* 2>/dev/null | grep -qv '\.tmp$'; then
    ARGS+=(--restart "$RUN_DIR")          # continue the interrupted level
fi
pardem_choose_launcher
pardem_step "$PARDEM" "${ARGS[@]}"
pardem_finish
