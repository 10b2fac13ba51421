#!/bin/bash
# pardem scaling sweep, job 1 of 2: array task K runs `pardem run CONFIG --set ...` with the
# overrides on line K of the list file (blank lines and # comments skipped; one override per word,
# KEY.PATH=VALUE without spaces; the word ranks=N runs that task on N of the allocated ranks).
# Submitted by `pardem submit scaling CONFIG --sweep KEY=V1,V2 ... | --list FILE`.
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
LIST={{LIST}}
: "${PARDEM_MAX_REQUEUES:=20}"

{{COMMON}}

pardem_setup
TASK=$SLURM_ARRAY_TASK_ID
LINE=$(grep -v '^[[:space:]]*\(#\|$\)' "$LIST" | sed -n "$((TASK + 1))p")
if [ -z "$LINE" ]; then pardem_log "error: $LIST has no line for task $TASK"; exit 1; fi
RANKS=${SLURM_NTASKS:-1}
read -ra WORDS <<<"$LINE"
for w in "${WORDS[@]}"; do
    case "$w" in
        ranks=*) RANKS=${w#ranks=} ;;
        *=*)     SETS+=(--set "$w") ;;
        *)       pardem_log "error: $LIST line for task $TASK: '$w' is not KEY.PATH=VALUE"; exit 1 ;;
    esac
done
RUN_DIR=${PARDEM_RUN_DIR:-$SLURM_SUBMIT_DIR/runs/$SLURM_JOB_NAME/${SLURM_ARRAY_JOB_ID}_${TASK}}
mkdir -p "$RUN_DIR"
echo "$LINE" > "$RUN_DIR/sweep_line.txt"
if [ -f "$RUN_DIR/summary.json" ]; then pardem_log "$RUN_DIR already holds a finished run"; exit 0; fi
ARGS=(run "$CONFIG" --out "$RUN_DIR" "${SETS[@]}")
if ls -d "$RUN_DIR"/checkpoints/step* 2>/dev/null | grep -qv '\.tmp$'; then
    ARGS+=(--restart "$RUN_DIR")
fi
pardem_choose_launcher "$RANKS"
pardem_step "$PARDEM" "${ARGS[@]}"
pardem_finish
