"""Run a uniaxial preset on one rank and keep ParaView snapshots of every level's second half.

The uniaxial protocol writes no HDF5 snapshots of its own (it records series and flow-function
results). For pictures of a sample through unloading, demoulding and unconfined failure, this
script runs the same protocol (``pardem.protocols.uniaxial.run_uniaxial``, nothing changed in it)
with a measurement hook: whenever a level's protocol takes a measurement (every 100 to 500 steps),
a snapshot is written to ``OUT/level_K/output.h5`` + ``output.xdmf`` if ``--every`` steps have
passed since the last one (and always at the level's first measurement). Draw them with
``pardem view OUT/level_K --all`` (scripts/paraview_view.py).

    python experiments/uniaxial/snapshot_run.py PRESET --out OUT [--every 2000] [--set KEY=VALUE ...]

One rank only (levels then run one after the other). Results are those of ``pardem run PRESET``.
"""
from __future__ import annotations

import argparse
import os
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, ROOT)

import pardem.protocols.uniaxial as uniaxial  # noqa: E402
from pardem import config  # noqa: E402
from pardem.io.snapshot import SnapshotWriter  # noqa: E402


class SnapshotHook:
    """Where the current level's snapshots go, and how often (steps)."""
    level_dir = None
    every = 2000
    writer = None
    last_step = None


class SnapshotTest(uniaxial.UniaxialTest):
    """The protocol's test, whose measurements also write a snapshot inside a level."""

    def measure(self, _ctx=None):
        m = super().measure(_ctx)
        hook = SnapshotHook
        if hook.level_dir is not None:
            if hook.writer is None:
                os.makedirs(hook.level_dir, exist_ok=True)
                hook.writer = SnapshotWriter(os.path.join(hook.level_dir, "output.h5"), self.sim)
            if hook.last_step is None or self.sim.step_count - hook.last_step >= hook.every:
                hook.writer.write_snapshot(self.sim)
                hook.last_step = self.sim.step_count
        return m


_run_level = uniaxial.run_level


def run_level_with_snapshots(cfg, uni, comm, out_dir, level, *args, **kwargs):
    SnapshotHook.level_dir = os.path.join(out_dir, f"level_{level['level']}")
    try:
        return _run_level(cfg, uni, comm, out_dir, level, *args, **kwargs)
    finally:
        if SnapshotHook.writer is not None:
            SnapshotHook.writer.close()
        SnapshotHook.level_dir = SnapshotHook.writer = SnapshotHook.last_step = None


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("preset", help="uniaxial preset TOML")
    p.add_argument("--out", required=True, help="run directory")
    p.add_argument("--every", type=int, default=2000, help="steps between snapshots within a level (default 2000)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY.PATH=VALUE")
    a = p.parse_args(argv)
    if a.every < 1:
        p.error(f"--every: must be a positive number of steps, got {a.every}")
    raw = config.load_raw(a.preset, a.overrides)
    SnapshotHook.every = a.every
    uniaxial.UniaxialTest = SnapshotTest
    uniaxial.run_level = run_level_with_snapshots
    summary = uniaxial.run_uniaxial(raw, a.out, overwrite=True)
    for r in summary.get("flow_function", []):
        print(f"sigma1 = {r['sigma1_kPa']:.2f} kPa  sigma_u = {r['sigma_u_kPa']:.3f} kPa")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
