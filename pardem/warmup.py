"""``pardem warmup``: compile and cache the Numba kernels of the usual runs once, during setup.

Numba compiles a kernel the first time it is called with a new combination of argument types
(a *specialisation*) and, with ``cache=True``, keeps the machine code in the cache directory
(``pardem/__pycache__/numba-<hash of all pardem sources>/``, see ``pardem/__init__.py``). A cached
specialisation is reused while the modification time and size of the file that defines the kernel,
the argument types and the CPU are those it was compiled for; otherwise it is compiled again. So a
fresh clone compiles on its first run, about 35 s of CPU per rank before the first steps.

The warm-up runs the scenes of those first runs, tiny and short, through ``pardem run`` (so that
they take the code paths of a real run): the uniaxial demo of ``make run`` with every stage and
both consolidation levels, the example rainfall scene, and the silo with a flat bottom, a conical
hopper and cohesive paired spheres. A kernel's argument types do not depend on the body count or
the stage lengths. They do not depend on the rank count either, except that several ranks use five
kernels one rank never calls (ghost packing and the exact-sum reduction tree); these are the same
for every scene. Hence the warm-up runs everything on one rank, then the demo's fill alone on two
(``scripts/setup.sh`` runs ``pardem warmup --if-needed`` on 1 and on 2 ranks; running all on two
ranks from the start would compile every kernel on both ranks at once). :class:`CompileLog`
records what was compiled (what ``tests/test_warmup.py`` checks), and each warm-up writes
:data:`MARKER` into the cache directory with the sources' modification times and sizes, from which
:func:`is_warm` tells whether the cache still holds it.
"""
from __future__ import annotations

import contextlib
import io
import json
import os
import shutil
import tempfile
import time

MARKER = "pardem-warm.json"

# (name, scene file relative to the repository root, --set overrides, extra `pardem run` options).
# The overrides shrink the runs (counts, stage time budgets in s) and let every stage end within a
# few hundred steps (low consolidation stresses, fast platens); none changes an argument type.
_SILO_SETS = ["silo.count=80", "silo.fill_height=0.01", "silo.settle_max_time=0.004",
              "silo.discharge_time=0.004", "silo.arch_time=0.002", "silo.measure_interval=50"]
DEMO_SETS = ["uniaxial.levels_kPa=[0.05,0.1]", "uniaxial.settle_max_time=0.004", "uniaxial.confined_speed=0.3",
             "uniaxial.unconfined_speed=0.3", "uniaxial.stage_max_time=0.004", "uniaxial.relax_time=0.0005",
             "uniaxial.measure_interval=50"]
DEMO = "experiments/uniaxial/demo.toml"
WARMUP_RUNS = (
    ("uniaxial demo", DEMO, ["uniaxial.count=60", *DEMO_SETS], []),
    ("rainfall scene", "experiments/examples/rainfall_mould.toml",
     ["insert.0.count=40", "insert.0.batch=20", "insert.0.batch_interval=0.001"], ["--steps", "300"]),
    ("silo", "experiments/silo/beverloo.toml", _SILO_SETS, []),
    ("hopper silo", "experiments/silo/hopper.toml", _SILO_SETS, []),
    ("cohesive silo", "experiments/silo/cohesive_limestone.toml", _SILO_SETS, []),
)
# what runs on several ranks, with its extra options there: the demo's fill and confined loading run
# on all ranks (its levels run side by side, one per rank, on the kernels the one-rank pass compiled)
MULTI_RANK_RUNS = {"uniaxial demo": ["--fill-only"]}


class CompileLog:
    """Context manager recording the Numba compilations (cache misses only) while it is open.

    ``entries``: one ``"module.function(argument types)"`` string per specialisation compiled at
    the top level, in order: the kernels a user waits for. ``nested``: how many further ones
    (helpers compiled into those, numba's own overloads) were compiled inside them."""

    def __init__(self):
        self.entries: list[str] = []
        self.nested = 0
        self._depth = 0

    def __enter__(self):
        from numba.core import event

        log = self

        class _Listener(event.Listener):
            def on_start(self, ev):
                if log._depth == 0:
                    d = ev.data
                    f = d["dispatcher"].py_func
                    log.entries.append(f"{f.__module__}.{f.__qualname__}({', '.join(str(a) for a in d['args'])})")
                else:
                    log.nested += 1
                log._depth += 1

            def on_end(self, ev):
                log._depth -= 1

        self._listener = _Listener()
        event.register("numba:compile", self._listener)
        return self

    def __exit__(self, *exc):
        from numba.core import event
        event.unregister("numba:compile", self._listener)
        return False


def cache_dir() -> str:
    """The Numba cache directory (``import pardem`` sets ``NUMBA_CACHE_DIR`` unless the user did)."""
    import pardem  # noqa: F401
    return os.environ["NUMBA_CACHE_DIR"]


def package_dir() -> str:
    return os.path.dirname(os.path.abspath(__file__))


def source_stamps() -> dict:
    """``{path: [mtime (s), size (bytes)]}`` of every pardem source file: what a cached kernel is
    valid for, besides its argument types and the CPU."""
    here = package_dir()
    stamps = {}
    for root, dirs, files in os.walk(here):
        dirs[:] = [d for d in dirs if d != "__pycache__"]
        for name in files:
            if name.endswith(".py"):
                st = os.stat(os.path.join(root, name))
                stamps[os.path.relpath(os.path.join(root, name), here)] = [st.st_mtime, st.st_size]
    return stamps


def _read_marker() -> dict:
    try:
        with open(os.path.join(cache_dir(), MARKER)) as fh:
            state = json.load(fh)
        return state if isinstance(state, dict) and isinstance(state.get("ranks"), dict) else {}
    except (OSError, ValueError):
        return {}


def is_warm(ranks=(1, 2)) -> bool:
    """True when warm-ups on each of ``ranks`` rank counts finished into the cache directory with
    the pardem sources as they are now (same modification times and sizes)."""
    state = _read_marker()
    return state.get("sources") == source_stamps() and all(str(r) in state["ranks"] for r in ranks)


def write_marker(comm, report: list[dict], seconds: float) -> None:
    """Record in the cache directory that a warm-up on ``comm.size`` ranks finished (rank 0 writes)."""
    compiled = comm.allreduce_sum(sum(len(r["compiled"]) for r in report))
    if comm.rank != 0:
        return
    stamps = source_stamps()
    state = _read_marker()
    if state.get("sources") != stamps:
        state = {"sources": stamps, "ranks": {}}
    state["ranks"][str(comm.size)] = {"seconds": round(seconds, 1), "compiled": int(compiled),
                                      "runs": [r["name"] for r in report]}
    path = os.path.join(cache_dir(), MARKER)
    with open(path + ".tmp", "w") as fh:
        json.dump(state, fh, indent=1)
    os.replace(path + ".tmp", path)


def warm_up(comm, pardem_main, root: str | None = None, quiet: bool = True) -> list[dict]:
    """Run :data:`WARMUP_RUNS` (on several ranks only :data:`MULTI_RANK_RUNS`) on ``comm``'s ranks,
    each as ``pardem_main(["run", ...])`` (``pardem.cli.main``).

    Returns one ``{name, seconds, compiled, nested}`` per run (``compiled``: this rank's
    :attr:`CompileLog.entries`). Raises RuntimeError naming a scene file that is missing (before
    any run) or a run that failed, with its output."""
    root = root or os.path.dirname(package_dir())
    runs = [r for r in WARMUP_RUNS if comm.size == 1 or r[0] in MULTI_RANK_RUNS]
    for _, path, _, _ in runs:
        if not os.path.exists(os.path.join(root, path)):
            raise RuntimeError(f"{os.path.join(root, path)}: scene file missing (the warm-up runs the "
                               f"repository's presets; pardem must be installed from a clone, pip install -e)")
    tmp = comm.bcast(tempfile.mkdtemp(prefix="pardem-warmup-") if comm.rank == 0 else None, root=0)
    report = []
    try:
        for name, path, sets, extra in runs:
            argv = ["run", os.path.join(root, path), "--out", os.path.join(tmp, name.replace(" ", "_")),
                    "--overwrite", *extra, *(MULTI_RANK_RUNS[name] if comm.size > 1 else [])]
            for s in sets:
                argv += ["--set", s]
            text = io.StringIO()
            t0 = time.perf_counter()
            with CompileLog() as log:
                with contextlib.ExitStack() as stack:
                    if quiet:
                        stack.enter_context(contextlib.redirect_stdout(text))
                        stack.enter_context(contextlib.redirect_stderr(text))
                    code = pardem_main(argv)
            if code != 0:
                raise RuntimeError(f"run '{name}' ({path}) exited with status {code}:\n{text.getvalue()}")
            report.append({"name": name, "seconds": time.perf_counter() - t0, "compiled": log.entries,
                           "nested": log.nested})
    finally:
        comm.barrier()
        if comm.rank == 0:
            shutil.rmtree(tmp, ignore_errors=True)
    return report


def add_arguments(p) -> None:
    p.add_argument("--if-needed", action="store_true",
                   help="do nothing when a warm-up on this many ranks already filled the cache for these sources")
    p.add_argument("--verbose", action="store_true", help="show the runs' output and list the compiled kernels")


def main(args, pardem_main) -> int:
    """``pardem warmup``: one line per run and a total on rank 0; status 1 when a run failed.
    ``pardem_main``: ``pardem.cli.main``, which runs each scene."""
    import sys
    from pardem.comm import get_comm
    comm = get_comm()
    where = cache_dir()
    if args.if_needed and is_warm((comm.size,)):
        if comm.rank == 0:
            print(f"pardem: warmup: the cache {where} is warm for {comm.size} rank(s); nothing to do")
        return 0
    t0 = time.perf_counter()
    try:
        report = warm_up(comm, pardem_main, quiet=not args.verbose)
    except RuntimeError as exc:
        if comm.rank == 0:
            print(f"pardem: warmup: error: {exc}", file=sys.stderr, flush=True)
        return 1
    seconds = time.perf_counter() - t0
    write_marker(comm, report, seconds)
    if comm.rank == 0:
        for r in report:
            print(f"pardem: warmup: {r['name']}: {r['seconds']:.1f} s, {len(r['compiled'])} kernels compiled "
                  f"(+{r['nested']} inside them)")
            if args.verbose:
                for e in r["compiled"]:
                    print(f"    {e}")
        print(f"pardem: warmup: done on {comm.size} rank(s) in {seconds:.1f} s; kernels cached in {where}",
              flush=True)
    return 0
