# ---- pardem job helpers (slurm/common.sh; pardem submit inserts this into every job script) ----
# Environment switches (set them before sbatch, or in the profile's modules' environment):
#   PARDEM_LAUNCHER      auto (default) | srun | mpirun | any launcher command line ("mpiexec -n 8")
#   PARDEM_SRUN_MPI      the srun --mpi= type to use (default: pmix if srun lists it, else pmi2)
#   PARDEM_MAX_REQUEUES  how often a job may requeue itself (default in each script)
set -u
PARDEM_SIGNALLED=0
PARDEM_STEP_PID=
PARDEM_RC=0

pardem_log() { echo "pardem job $(date +%H:%M:%S): $*" >&2; }

pardem_setup() {
    if [ ${#PARDEM_MODULES[@]} -gt 0 ]; then
        if ! type module >/dev/null 2>&1; then
            for f in /etc/profile.d/lmod.sh /etc/profile.d/modules.sh /usr/share/lmod/lmod/init/bash \
                     /usr/share/modules/init/bash; do
                if [ -f "$f" ]; then . "$f"; break; fi
            done
        fi
        module load "${PARDEM_MODULES[@]}" || { pardem_log "module load ${PARDEM_MODULES[*]} failed"; exit 1; }
    fi
    # one thread per rank: the parallelism is MPI ranks, not Numba/OpenMP threads
    export NUMBA_NUM_THREADS=${NUMBA_NUM_THREADS:-1}
    export OMP_NUM_THREADS=${OMP_NUM_THREADS:-1}
    pardem_log "job ${SLURM_JOB_ID:-?} (${SLURM_JOB_NAME:-?}) on ${SLURM_JOB_NODELIST:-?}," \
               "${SLURM_NTASKS:-1} task(s), restart ${SLURM_RESTART_COUNT:-0}"
}

# LAUNCH=(...): how to start an MPI program on the allocation's ranks. srun needs a PMI the MPI
# library understands; without pmix/pmi2 in `srun --mpi=list` fall back to mpirun (which reads the
# allocation from Slurm itself).
pardem_choose_launcher() {
    local n=${1:-${SLURM_NTASKS:-1}}
    local types
    case "${PARDEM_LAUNCHER:-auto}" in
        srun)   LAUNCH=(srun -n "$n" ${PARDEM_SRUN_MPI:+--mpi=$PARDEM_SRUN_MPI}) ;;
        mpirun) LAUNCH=(mpirun -n "$n") ;;
        auto)
            if [ -n "${PARDEM_SRUN_MPI:-}" ]; then
                LAUNCH=(srun -n "$n" --mpi="$PARDEM_SRUN_MPI")
            elif [ -n "${SLURM_MPI_TYPE:-}" ] && [ "${SLURM_MPI_TYPE}" != none ]; then
                LAUNCH=(srun -n "$n")
            else
                types=$(srun --mpi=list 2>&1 || true)
                if grep -qw pmix <<<"$types"; then LAUNCH=(srun -n "$n" --mpi=pmix)
                elif grep -qw pmi2 <<<"$types"; then LAUNCH=(srun -n "$n" --mpi=pmi2)
                else LAUNCH=(mpirun -n "$n")
                fi
            fi ;;
        *)      read -ra LAUNCH <<<"$PARDEM_LAUNCHER" ;;
    esac
    pardem_log "launcher: ${LAUNCH[*]}"
}

# Slurm sends USR1 to this shell (--signal=B:USR1@seconds) before the time limit: pass it on to the
# pardem step, which writes a checkpoint and exits with status 75.
pardem_on_signal() {
    PARDEM_SIGNALLED=1
    pardem_log "received USR1 (time limit near); forwarding it to the pardem step ${PARDEM_STEP_PID:-(not started)}"
    if [ -n "$PARDEM_STEP_PID" ]; then kill -USR1 "$PARDEM_STEP_PID" 2>/dev/null || true; fi
}
trap pardem_on_signal USR1

# pardem_step CMD ARGS...: run under $LAUNCH in the background, wait (again after each trapped
# signal) until it ends; its status goes to PARDEM_RC.
pardem_step() {
    pardem_log "step: ${LAUNCH[*]} $*"
    "${LAUNCH[@]}" "$@" &
    PARDEM_STEP_PID=$!
    if [ "$PARDEM_SIGNALLED" = 1 ]; then kill -USR1 "$PARDEM_STEP_PID" 2>/dev/null || true; fi
    while :; do
        wait "$PARDEM_STEP_PID"
        PARDEM_RC=$?
        kill -0 "$PARDEM_STEP_PID" 2>/dev/null || break
    done
    PARDEM_STEP_PID=
    pardem_log "step exited with status $PARDEM_RC"
}

# After the step: 0 ends the job; 75 (checkpointed on the signal), or any failure once the signal
# came, requeues the job (same job id, same run directory) so that it continues with --restart; if
# the job cannot be requeued it is resubmitted with the same run directory.
pardem_finish() {
    local rc=$PARDEM_RC n=$(( ${SLURM_RESTART_COUNT:-0} + ${PARDEM_RESUBMITS:-0} ))
    if [ "$rc" -eq 0 ]; then exit 0; fi
    if [ "$rc" -ne 75 ] && [ "$PARDEM_SIGNALLED" != 1 ]; then
        pardem_log "pardem failed (status $rc); not requeueing"; exit "$rc"
    fi
    if [ "$n" -ge "${PARDEM_MAX_REQUEUES}" ]; then
        pardem_log "stopped by the time limit, already requeued $n time(s) (PARDEM_MAX_REQUEUES=${PARDEM_MAX_REQUEUES}); giving up"
        exit "$rc"
    fi
    [ "$rc" -eq 75 ] || pardem_log "the signal ended the step before it could checkpoint (status $rc): it starts again"
    pardem_log "requeueing job $SLURM_JOB_ID to continue in $RUN_DIR (requeue $((n + 1)) of at most ${PARDEM_MAX_REQUEUES})"
    if scontrol requeue "$SLURM_JOB_ID"; then
        sleep 120 & wait $!        # Slurm ends this shell as part of the requeue
        exit 75
    fi
    local array=()
    if [ -n "${SLURM_ARRAY_TASK_ID:-}" ]; then array=(--array="$SLURM_ARRAY_TASK_ID"); fi
    pardem_log "scontrol requeue refused; resubmitting the same script instead (dependent jobs do not wait for it)"
    sbatch "${array[@]}" --job-name="$SLURM_JOB_NAME" \
        --export=ALL,PARDEM_RUN_DIR="$RUN_DIR",PARDEM_RESUBMITS=$(( ${PARDEM_RESUBMITS:-0} + 1 )) "$0" || exit "$rc"
    exit 75
}
# ---- end of pardem job helpers ----
