#!/bin/bash
# pardem uniaxial flow function, job 3 of 3: gather the levels into flow_function.csv and plots.
# Submitted with --dependency=afterany:<level array>, so it also runs when levels failed: it then
# names the missing levels and exits non-zero instead of plotting a partial flow function silently.
#SBATCH --job-name={{NAME}}
#SBATCH --partition={{PARTITION}}
#SBATCH --nodes=1
#SBATCH --ntasks=1
#SBATCH --time={{COLLECT_TIME_LIMIT}}
#SBATCH --open-mode=append
#SBATCH --output={{LOG_DIR}}/slurm-%j.out
{{SBATCH_EXTRA}}
PARDEM_MODULES=({{MODULES}})
PARDEM={{PARDEM}}
: "${PARDEM_MAX_REQUEUES:=0}"

{{COMMON}}

pardem_setup
: "${PARDEM_RUN_DIR:?set by pardem submit: the run directory of the fill job}"
RUN_DIR=$PARDEM_RUN_DIR
if [ ! -f "$RUN_DIR/fill.json" ]; then
    pardem_log "error: $RUN_DIR holds no fill (fill.json): the fill job failed or was cancelled; no flow function"
    exit 1
fi
"$PARDEM" collect "$RUN_DIR"
rc=$?
if [ "$rc" -ne 0 ]; then pardem_log "error: pardem collect exited $rc: the flow function is incomplete"; fi
exit "$rc"
