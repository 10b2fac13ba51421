#!/usr/bin/env bash
# Idempotent project setup, used by `make setup|run|test|bench`.
#   system MPI + parallel HDF5 -> .venv -> mpi4py (source, system MPI)
#   -> h5py (source, HDF5_MPI=ON) -> pip install -e '.[test]' -> pardem warmup (Numba kernels cached)
# A second call with nothing changed only checks a stamp and imports (seconds); after an edit of the
# pardem sources it compiles the kernels again (pardem warmup).
# Cluster overrides: MPICC, MPIRUN, PARDEM_HDF5_DIR (or HDF5_DIR), PYTHON, PARDEM_VENV.
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$PWD
VENV=${PARDEM_VENV:-$ROOT/.venv}
PY=${PYTHON:-python3}
OVERRIDDEN=${MPICC:-}${MPIRUN:-}${PARDEM_HDF5_DIR:-}${HDF5_DIR:-}   # site setup given: never apt-get
export MPICC=${MPICC:-mpicc}
MPIRUN=${MPIRUN:-mpirun}
APT_PKGS="openmpi-bin libopenmpi-dev libhdf5-openmpi-dev pkg-config"
log() { echo "setup: $*"; }
die() { echo "setup: ERROR: $*" >&2; exit 1; }
run_logged() { "$@" >>"$LOG" 2>&1 || { tail -n 40 "$LOG" >&2; die "failed: $* (full log: $LOG)"; }; }

multiarch() { dpkg-architecture -qDEB_HOST_MULTIARCH 2>/dev/null || gcc -print-multiarch 2>/dev/null || echo "$(uname -m)-linux-gnu"; }
HDF5_DIR=${PARDEM_HDF5_DIR:-${HDF5_DIR:-/usr/lib/$(multiarch)/hdf5/openmpi}}

HASH=$( { cat pyproject.toml scripts/setup.sh; echo "$HDF5_DIR $MPICC $PY"; } | sha256sum | cut -c1-16)
STAMP="$VENV/.pardem-setup-$HASH"
VPY="$VENV/bin/python"

missing() {
    command -v "$MPICC" >/dev/null || echo -n "$MPICC "
    command -v "$MPIRUN" >/dev/null || echo -n "$MPIRUN "
    [[ -d $HDF5_DIR ]] || echo -n "$HDF5_DIR"
}
have_system() { [[ -z $(missing) ]]; }
# source build = one MPI.*.so linked to the system libmpi (PyPI wheels ship per-ABI MPI.<abi>.*.so stubs)
ok_mpi4py()  { "$VPY" -c "
import glob, os, subprocess, mpi4py
so = glob.glob(os.path.join(os.path.dirname(mpi4py.__file__), 'MPI.*.so'))
assert len(so) == 1 and 'libmpi' in subprocess.run(['ldd', so[0]], capture_output=True, text=True).stdout" 2>/dev/null; }
ok_h5py()    { "$VPY" -c "import h5py; assert h5py.get_config().mpi" 2>/dev/null; }
# -P: do not let the cwd's pardem/ stand in for the installed (editable) package
ok_project() { [[ -x $VENV/bin/pardem ]] && "$VPY" -P -c "
import os, sys, pardem, numpy, numba, matplotlib, tqdm, pytest, pytest_timeout
assert os.path.realpath(pardem.__file__).startswith(os.path.realpath(sys.argv[1]) + os.sep)" "$ROOT" 2>/dev/null; }

# Last step (6.), on the fast path too: compile and cache the Numba kernels of the demo, plain scenes,
# uniaxial and silo runs, so that the first run does not wait for them (pardem/warmup.py); once per
# state of the pardem sources. PARDEM_WARMUP=0 skips it (the first runs then compile).
if [[ $(id -u) == 0 ]]; then export OMPI_ALLOW_RUN_AS_ROOT=1 OMPI_ALLOW_RUN_AS_ROOT_CONFIRM=1; fi
warm() {
    [[ ${PARDEM_WARMUP:-1} == 0 ]] ||
        "$VPY" -P -c "import sys, pardem.warmup as w; sys.exit(0 if w.is_warm((1, 2)) else 1)" 2>/dev/null
}
warm_up() {
    local t0=$SECONDS log=$VENV/pardem-warmup.log
    log "compiling the Numba kernels (pardem warmup on 1 rank, then 2; output in ${log#$ROOT/})"
    if "$VENV/bin/pardem" warmup --if-needed >"$log" 2>&1 &&
       "$MPIRUN" -n 2 --oversubscribe "$VENV/bin/pardem" warmup --if-needed >>"$log" 2>&1; then
        log "kernels compiled and cached in $((SECONDS - t0)) s"
    else   # not fatal: the first run compiles what it needs, and the next setup tries again
        tail -n 20 "$log" >&2
        log "WARNING: warm-up failed after $((SECONDS - t0)) s (full output: $log); first runs will compile"
    fi
}

# Fast path: nothing changed since the last complete run.
if [[ -f $STAMP ]] && have_system && ok_mpi4py && ok_h5py && ok_project; then
    warm || warm_up
    log "up to date (${STAMP#$ROOT/}); nothing to do"
    exit 0
fi

# 1. System MPI + parallel HDF5.
if have_system; then
    log "system MPI ok: $(command -v "$MPICC"), $(command -v "$MPIRUN"); parallel HDF5: $HDF5_DIR"
elif [[ $(id -u) == 0 ]] && command -v apt-get >/dev/null && [[ -z $OVERRIDDEN ]]; then
    log "installing system packages: apt-get install -y $APT_PKGS"
    DEBIAN_FRONTEND=noninteractive apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $APT_PKGS >/dev/null
    have_system || die "still missing after apt-get install: $(missing)"
else
    die "missing $(missing) (MPI compiler, launcher, parallel HDF5 dir): run 'sudo apt-get install -y $APT_PKGS', or on a cluster 'module load <mpi> <hdf5-parallel>' and set MPICC=... PARDEM_HDF5_DIR=<hdf5 prefix>"
fi

# 2. Virtual environment.
if [[ ! -x $VPY ]]; then
    log "creating $VENV with $PY (then upgrading pip/setuptools/wheel)"
    "$PY" -m venv "$VENV"
    FRESH=1
else
    log "venv exists: $VENV"
fi
LOG="$VENV/pardem-setup.log"   # full pip/apt output; tail shown on failure
: >"$LOG"
PIP=(run_logged "$VPY" -m pip install)
if [[ -n ${FRESH:-} ]]; then "${PIP[@]}" --upgrade pip setuptools wheel; fi

# 3. mpi4py from source against the system MPI.
if ok_mpi4py; then
    log "mpi4py ok (source build linked to system libmpi)"
else
    log "building mpi4py from source with MPICC=$MPICC"
    "${PIP[@]}" --no-binary=mpi4py mpi4py
    ok_mpi4py || die "mpi4py is not a source build against $MPICC"
fi

# 4. h5py from source with MPI (parallel HDF5).
if ok_h5py; then
    log "h5py ok (MPI enabled)"
else
    log "installing h5py build deps (setuptools Cython numpy numba pkgconfig)"
    "${PIP[@]}" --upgrade setuptools Cython pkgconfig numpy numba
    log "building h5py from source: CC=mpicc HDF5_MPI=ON HDF5_DIR=$HDF5_DIR (takes minutes)"
    CC=$MPICC HDF5_MPI=ON HDF5_DIR=$HDF5_DIR "${PIP[@]}" --no-binary=h5py --no-build-isolation h5py
    if ! ok_h5py; then   # e.g. a serial h5py wheel in pip's cache
        log "h5py lacks MPI; rebuilding without pip cache"
        CC=$MPICC HDF5_MPI=ON HDF5_DIR=$HDF5_DIR "${PIP[@]}" --no-binary=h5py --no-build-isolation \
            --no-cache-dir --force-reinstall --no-deps h5py
        ok_h5py || die "h5py built without MPI (check HDF5_DIR=$HDF5_DIR is a parallel HDF5)"
    fi
fi

# 5. The project itself (editable) with test extras.
log "pip install -e '.[test]'"
"${PIP[@]}" -e "$ROOT[test]"
ok_project || die "pardem not importable from $VENV as an editable install of $ROOT"
ok_mpi4py && ok_h5py || die "pip install -e replaced the MPI builds of mpi4py/h5py"

rm -f "$VENV"/.pardem-setup-*
touch "$STAMP"
warm || warm_up
log "done (${STAMP#$ROOT/})"
