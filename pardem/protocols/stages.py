"""A reusable stage machine for experiment protocols (uniaxial test, silo, scaling study).

A :class:`Stage` has a name, an action run when it starts (move a wall, remove
the mould, switch periodicity off, ...), an exit condition evaluated every
``check_interval`` steps on reduced (rank-independent) measurements, a
simulated-time budget, and a progress estimate for the ETA. :func:`run_stage`
advances the simulation, records measurements into a :class:`SeriesRecorder`
and prints progress on rank 0. A stage that exhausts its budget ends with
``StageResult.reason == "time budget"`` and a clear message; one whose run
becomes unstable ends with ``reason == "unstable"`` and the engine's message
(the simulation must not be continued). Either way the caller keeps the data
recorded so far.
"""
from __future__ import annotations

import csv
import math
import os
import sys
import time
from dataclasses import dataclass, field
from typing import Callable

from pardem.engine import InstabilityError


@dataclass
class Stage:
    """One protocol stage; see the module docstring. Times in s (simulated)."""

    name: str
    done: Callable[[object], bool]
    max_time: float
    enter: Callable[[object], None] | None = None
    progress: Callable[[object], float] | None = None
    check_interval: int = 200
    record_interval: int = 1000


@dataclass
class StageResult:
    name: str
    reason: str                 # "condition" | "time budget" | "unstable"
    steps: int
    sim_time: float
    wall_time: float
    message: str = ""


class SeriesRecorder:
    """Time series of measurement dicts, per stage, written as CSV by rank 0."""

    def __init__(self):
        self.rows: list[dict] = []

    def add(self, row: dict):
        self.rows.append(dict(row))

    def stage_rows(self, stage: str) -> list[dict]:
        return [r for r in self.rows if r.get("stage") == stage]

    def write_csv(self, path: str):
        if not self.rows:
            return
        keys = list(self.rows[0].keys())
        for r in self.rows:
            for k in r:
                if k not in keys:
                    keys.append(k)
        with open(path, "w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=keys)
            w.writeheader()
            for r in self.rows:
                w.writerow(r)


@dataclass
class StageProgress:
    """Progress line on rank 0: stage, simulated time, steps/s, estimated time to the end of the stage."""

    enabled: bool = True
    stream: object = field(default_factory=lambda: sys.stdout)
    min_interval_s: float = 2.0
    _last: float = 0.0

    def report(self, stage: str, sim, steps_done: int, elapsed: float, fraction: float, extra: str = "",
               force: bool = False):
        if not self.enabled:
            return
        now = time.perf_counter()
        if not force and now - self._last < self.min_interval_s:
            return
        self._last = now
        rate = steps_done / elapsed if elapsed > 0 else 0.0
        eta = elapsed * (1 - fraction) / fraction if 0 < fraction <= 1 else math.inf
        eta_s = f"{eta:,.0f} s" if math.isfinite(eta) else "?"
        self.stream.write(f"[{stage}] t = {sim.time:.5g} s  {rate:,.0f} steps/s  {100 * fraction:5.1f} %  "
                          f"ETA {eta_s}  {extra}\n")
        self.stream.flush()


def run_stage(ctx, stage: Stage, measure: Callable[[object], dict], recorder: SeriesRecorder,
              progress: StageProgress, describe: Callable[[dict], str] = lambda m: "") -> StageResult:
    """Run one stage on ``ctx.sim`` until its condition holds or its time budget is spent."""
    sim = ctx.sim
    if stage.enter is not None:
        stage.enter(ctx)
    t0 = sim.time
    s0 = sim.step_count
    w0 = time.perf_counter()
    since_record = stage.record_interval
    reason = "condition"
    while True:
        if since_record >= stage.record_interval:
            m = measure(ctx)
            m["stage"] = stage.name
            recorder.add(m)
            since_record = 0
            frac = stage.progress(ctx) if stage.progress else (sim.time - t0) / stage.max_time
            progress.report(stage.name, sim, sim.step_count - s0, time.perf_counter() - w0,
                            max(0.0, min(1.0, frac)), describe(m))
        if stage.done(ctx):
            break
        if sim.time - t0 >= stage.max_time:
            reason = "time budget"
            break
        try:
            sim.run(steps=stage.check_interval, callback_interval=stage.check_interval)
        except InstabilityError as exc:        # collective: every rank stops here together
            elapsed = time.perf_counter() - w0
            return StageResult(stage.name, "unstable", sim.step_count - s0, sim.time - t0, elapsed,
                               f"stage '{stage.name}' stopped: {exc}")
        since_record += stage.check_interval
    m = measure(ctx)
    m["stage"] = stage.name
    recorder.add(m)
    elapsed = time.perf_counter() - w0
    progress.report(stage.name, sim, sim.step_count - s0, elapsed, 1.0, describe(m) + f" [{reason}]", force=True)
    msg = "" if reason == "condition" else (f"stage '{stage.name}' ended by its time budget "
                                           f"({stage.max_time:g} s simulated) before its condition was met")
    return StageResult(stage.name, reason, sim.step_count - s0, sim.time - t0, elapsed, msg)


def ensure_dir(path: str):
    os.makedirs(path, exist_ok=True)
