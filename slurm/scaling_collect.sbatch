#!/bin/bash
# pardem scaling sweep, job 2 of 2: gather every task's summary.json into one CSV
# (runs/<name>/<array job id>_scaling.csv); exits non-zero naming the tasks without a summary.
# Submitted with --dependency=afterany:<array> and PARDEM_ARRAY_JOB_ID=<array job id>.
#SBATCH --job-name={{NAME}}
#SBATCH --partition={{PARTITION}}
#SBATCH --nodes=1
#SBATCH --ntasks=1
#SBATCH --time={{COLLECT_TIME_LIMIT}}
#SBATCH --open-mode=append
#SBATCH --output={{LOG_DIR}}/slurm-%j.out
{{SBATCH_EXTRA}}
PARDEM_MODULES=({{MODULES}})
PYTHON={{PYTHON}}
LIST={{LIST}}
: "${PARDEM_MAX_REQUEUES:=0}"

{{COMMON}}

pardem_setup
: "${PARDEM_ARRAY_JOB_ID:?set by pardem submit: the job id of the scaling array}"
BASE=$SLURM_SUBMIT_DIR/runs/$SLURM_JOB_NAME
"$PYTHON" -m pardem.submit scaling-collect --list "$LIST" --base "$BASE" --array-job "$PARDEM_ARRAY_JOB_ID" \
    --out "$BASE/${PARDEM_ARRAY_JOB_ID}_scaling.csv"
