"""Protocols interrupted by SIGUSR1 mid-stage continue with --restart to the uninterrupted result, bitwise.

The signal is sent by the process to itself once the simulation has passed given
steps (a wrapper around Simulation.run), so the interruption points are exact:
a uniaxial run is stopped in confined loading and again in the unconfined
compression of its level; a silo in its fill and again during discharge (bodies
being removed), with interval checkpoints as well. Each stop exits with status 75 and a message naming the signal
and --restart; the finished runs' results, series and stage counters equal the
uninterrupted run's exactly (wall times aside).
"""
import json
import os
import signal
from pathlib import Path

import pytest

from pardem import cli
from pardem.engine import Simulation

ROOT = Path(__file__).resolve().parents[1]
UNIAXIAL = str(ROOT / "tests" / "data" / "uniaxial_tiny.toml")
SILO = str(ROOT / "tests" / "data" / "silo_tiny.toml")
ONE_LEVEL = ["--set", "uniaxial.levels_kPa=[2.0]", "--set", "uniaxial.unconfined_max_strain=0.03"]
SHORT_SILO = ["--set", "silo.settle_max_time=0.1", "--set", "silo.discharge_time=0.15"]


@pytest.fixture
def signal_after(monkeypatch):
    """signal_after(n1, n2, ...): SIGUSR1 to this process once the step count has passed n1, then n2, ..."""
    pending = []
    original = Simulation.run

    def run(self, *args, **kwargs):
        out = original(self, *args, **kwargs)
        if pending and self.step_count >= pending[0]:
            pending.pop(0)
            os.kill(os.getpid(), signal.SIGUSR1)
        return out

    monkeypatch.setattr(Simulation, "run", run)

    def arm(*steps):
        pending[:] = sorted(steps)
        return pending
    return arm


def _strip(x):
    """Results without wall times, paths and the load report (they differ between runs by nature; the
    load report covers the part of a run since its last start)."""
    if isinstance(x, dict):
        return {k: _strip(v) for k, v in x.items()
                if k not in ("wall_time", "wall_time_s", "wall_time_this_invocation_s", "checkpoint",
                             "load_balance")}
    if isinstance(x, list):
        return [_strip(v) for v in x]
    return x


def _json(path):
    return _strip(json.loads(Path(path).read_text()))


def _series(path):
    """A series CSV without its wall-clock column (``wall_s``, the silo's)."""
    import csv
    with open(path) as fh:
        rows = list(csv.DictReader(fh))
    assert rows
    return [{k: v for k, v in r.items() if k != "wall_s"} for r in rows]


def _interrupted(capsys, argv):
    assert cli.main(argv) == 75
    err = capsys.readouterr().err
    assert "received SIGUSR1" in err and "--restart" in err, err
    return err


def test_uniaxial_interrupted_twice_continues_bitwise(tmp_path, capsys, signal_after):
    a, b = tmp_path / "A", tmp_path / "B"
    assert cli.main(["run", UNIAXIAL, "--out", str(a), *ONE_LEVEL]) == 0
    # fill 7 800 steps, confined_0 to ~23 000, level 0: unloading, relax, unconfined ~26 300 to ~39 000
    left = signal_after(12000, 32000)
    err = _interrupted(capsys, ["run", UNIAXIAL, "--out", str(b), *ONE_LEVEL])
    assert "stage 'confined_0'" in err and len(left) == 1
    assert not (b / "fill.json").exists() and (b / "checkpoints").is_dir()
    err = _interrupted(capsys, ["run", UNIAXIAL, "--out", str(b), *ONE_LEVEL, "--restart", str(b)])
    assert "stage 'unconfined'" in err and not left
    assert (b / "fill.json").exists() and (b / "level_0" / "checkpoints").is_dir()
    assert cli.main(["run", UNIAXIAL, "--out", str(b), *ONE_LEVEL, "--restart", str(b)]) == 0
    for f in ("fill.json", "level_0/result.json", "summary.json"):
        assert _json(b / f) == _json(a / f), f
    for f in ("loading_series.csv", "level_0/series.csv"):
        assert (b / f).read_text() == (a / f).read_text(), f
    assert _json(a / "level_0/result.json")["sigma_u_kPa"] > 0
    # the summary's wall time is the whole run's, the invocations before each restart included
    from pardem.protocols.uniaxial import run_wall_time
    s = json.loads((b / "summary.json").read_text())
    parts = json.loads((b / "fill.json").read_text())["wall_time_s"], \
        json.loads((b / "level_0/result.json").read_text())["wall_time_s"]
    assert s["wall_time_s"] == run_wall_time(parts[0], [parts[1]], 1, True)
    assert s["wall_time_s"] > s["wall_time_this_invocation_s"] > 0


def test_silo_interrupted_in_fill_and_discharge_continues_bitwise(tmp_path, capsys, signal_after):
    a, b = tmp_path / "A", tmp_path / "B"
    assert cli.main(["run", SILO, "--out", str(a), *SHORT_SILO]) == 0
    left = signal_after(3000, 9000)           # the fill ends by its budget at ~5 500 steps
    every = [*SHORT_SILO, "--set", "output.checkpoint_interval=2500"]    # B also checkpoints on its own
    err = _interrupted(capsys, ["run", SILO, "--out", str(b), *every])
    assert "stage 'fill'" in err and len(left) == 1
    assert len(os.listdir(b / "checkpoints")) == 2          # at the interval, then on the signal
    err = _interrupted(capsys, ["run", SILO, "--out", str(b), *every, "--restart", str(b)])
    assert "stage 'discharge'" in err and not left
    assert cli.main(["run", SILO, "--out", str(b), *every, "--restart", str(b)]) == 0
    sa, sb = _json(a / "summary.json"), _json(b / "summary.json")
    assert sa["discharged_bodies"] > 20
    assert sb == sa
    assert _series(b / "series.csv") == _series(a / "series.csv")


def test_protocol_restart_refusals(tmp_path, capsys):
    out = tmp_path / "none"
    assert cli.main(["run", SILO, "--out", str(out), "--restart", str(out)]) == 2
    assert "no checkpoint" in capsys.readouterr().err
    assert cli.main(["run", SILO, "--out", str(out), "--restart", str(tmp_path)]) == 2
    assert "its own directory" in capsys.readouterr().err
    assert cli.main(["run", UNIAXIAL, "--out", str(out), "--restart", str(out)]) == 2
    assert "no checkpoint of the fill" in capsys.readouterr().err


FAST_SILO = ["--set", "silo.settle_max_time=0.03", "--set", "silo.discharge_time=0.03"]


@pytest.mark.mpi(n=2, timeout=600)
def test_signal_on_one_rank_stops_all_ranks_and_continues_bitwise(mpi_tmp_path, capsys, signal_after):
    """2 ranks: SIGUSR1 reaches rank 1 only; both ranks checkpoint and exit 75; the restart equals run A."""
    import mpi_helper as mh
    a, b = mpi_tmp_path / "A", mpi_tmp_path / "B"
    assert cli.main(["run", SILO, "--out", str(a), *FAST_SILO]) == 0
    if mh.world_rank() == 1:
        signal_after(1000)
    assert cli.main(["run", SILO, "--out", str(b), *FAST_SILO]) == 75
    err = capsys.readouterr().err
    if mh.world_rank() == 0:
        assert "received a signal on another rank in stage 'fill'" in err, err
    assert cli.main(["run", SILO, "--out", str(b), *FAST_SILO, "--restart", str(b)]) == 0
    if mh.world_rank() != 0:
        return                               # rank 0 writes the results (the other may return first)
    sa, sb = _json(a / "summary.json"), _json(b / "summary.json")
    assert sb == sa and sa["ranks"] == 2
    assert _series(b / "series.csv") == _series(a / "series.csv")


@pytest.mark.mpi(n=2, timeout=600)
def test_level_groups_interrupted_on_one_rank_continue_bitwise(mpi_tmp_path, capsys, signal_after):
    """2 ranks, 2 levels side by side (one per rank): SIGUSR1 reaches rank 1 during its level; rank 1
    checkpoints, rank 0 finishes its level; both exit 75; the restart keeps level 0, continues level 1
    and equals the uninterrupted run."""
    import mpi_helper as mh
    short = ["--set", "uniaxial.unconfined_max_strain=0.03"]
    a, b = mpi_tmp_path / "A", mpi_tmp_path / "B"
    assert cli.main(["run", UNIAXIAL, "--out", str(a), *short]) == 0
    capsys.readouterr()
    if mh.world_rank() == 1:
        signal_after(44000)          # loading ends at step 39 400; level 1 (rank 1) is then unloading or relaxing
    assert cli.main(["run", UNIAXIAL, "--out", str(b), *short]) == 75
    err = capsys.readouterr().err
    if mh.world_rank() == 1:
        assert "received SIGUSR1 in stage '" in err and "level_1" in err, err
    else:
        assert "a level on another rank group was interrupted" in err and "--restart" in err, err
    assert (b / "level_0" / "result.json").exists() and not (b / "level_1" / "result.json").exists()
    assert cli.main(["run", UNIAXIAL, "--out", str(b), *short, "--restart", str(b)]) == 0
    if mh.world_rank() != 0:
        return
    for f in ("level_0/result.json", "level_1/result.json"):
        assert _json(b / f) == _json(a / f), f
    assert (b / "level_1" / "series.csv").read_text() == (a / "level_1" / "series.csv").read_text()
    assert _json(b / "summary.json")["flow_function"] == _json(a / "summary.json")["flow_function"]
