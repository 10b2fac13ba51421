"""``pardem warmup`` (issue 25): after setup's warm-up the demo's first run compiles no kernel."""
import json
import subprocess
import sys
from pathlib import Path

import pytest
from numba import njit

import mpi_helper as mh
from pardem import warmup
from pardem.comm import SerialComm

ROOT = Path(__file__).resolve().parents[1]
PARDEM = [sys.executable, "-m", "pardem.cli"]

# `pardem run ARGS` on every rank under a CompileLog; one line per rank (after a line break): what it compiled
_LOGGED_RUN = """
import json, sys
from pardem.cli import main
from pardem.comm import get_comm
from pardem.warmup import CompileLog
with CompileLog() as log:
    code = main(sys.argv[1:])
print("\\nCOMPILED " + json.dumps({"rank": get_comm().rank, "code": code, "entries": log.entries}), flush=True)
"""


def test_compile_log_records_each_new_specialisation_once():
    @njit
    def twice(x):
        return 2 * x

    with warmup.CompileLog() as log:
        twice(1)
        twice(2)
        twice(1.5)
    assert len(log.entries) == 2, log.entries
    assert "twice(int64)" in log.entries[0] and "twice(float64)" in log.entries[1]
    with warmup.CompileLog() as log:
        twice(3)
    assert log.entries == [] and log.nested == 0


class _TwoRanks(SerialComm):
    size = 2


def test_is_warm_needs_every_rank_count_and_the_same_sources(tmp_path, monkeypatch):
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path))
    assert not warmup.is_warm((1,))
    warmup.write_marker(SerialComm(), [{"name": "x", "compiled": ["k(int64)"]}], 1.0)
    assert warmup.is_warm((1,)) and not warmup.is_warm((1, 2))
    warmup.write_marker(_TwoRanks(), [{"name": "x", "compiled": []}], 1.0)
    assert warmup.is_warm((1, 2))
    stamps = warmup.source_stamps()
    first = sorted(stamps)[0]
    stamps[first] = [stamps[first][0] + 1.0, stamps[first][1]]       # a source touched since
    monkeypatch.setattr(warmup, "source_stamps", lambda: stamps)
    assert not warmup.is_warm((1,))


def test_demo_on_two_ranks_compiles_nothing_after_the_warmup(tmp_path):
    """The demo of ``make run`` (its 1000 bodies, 2 ranks) through every stage, briefly: no kernel
    may be compiled. The warm-up ran it with 60 bodies, so this also checks that the body count
    does not change what is compiled."""
    env = mh.mpi_env()
    sources = warmup.source_stamps()
    if not warmup.is_warm((1, 2)):       # `make setup` warmed the cache, unless a source changed since
        for launch in ([], mh.mpirun_cmd(2)):
            done = subprocess.run([*launch, *PARDEM, "warmup", "--if-needed"], capture_output=True, text=True,
                                  timeout=900, env=env, cwd=ROOT)
            assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    cmd = [*mh.mpirun_cmd(2), sys.executable, "-c", _LOGGED_RUN, "run", str(ROOT / warmup.DEMO),
           "--out", str(tmp_path / "demo")]
    for s in warmup.DEMO_SETS:
        cmd += ["--set", s]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=600, env=env, cwd=ROOT)
    if warmup.source_stamps() != sources:      # edited meanwhile (a shared working tree): another cache
        pytest.skip("a pardem source changed during the test; its kernels were compiled afresh")
    # mpirun merges the ranks' output: another rank's unfinished line may stand before ours, and
    # another rank's text may follow ours on the same line (read the one JSON object, not the rest)
    decode = json.JSONDecoder().raw_decode
    rows = [decode(line.split("COMPILED ", 1)[1])[0] for line in res.stdout.splitlines() if "COMPILED {" in line]
    assert len(rows) == 2, res.stdout[-3000:] + res.stderr[-3000:]
    for r in rows:
        assert r["code"] == 0, res.stdout[-3000:] + res.stderr[-3000:]
        assert r["entries"] == [], f"rank {r['rank']} compiled {len(r['entries'])} kernels: {r['entries'][:4]}"
