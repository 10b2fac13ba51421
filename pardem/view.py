"""``pardem view DIR``: ParaView pictures of a run's snapshots.

Runs ``scripts/paraview_view.py`` (spheres at their true radius, coloured by speed, with the walls of
the run's configuration; see that script) under ParaView's ``pvpython``: under a virtual display
(``xvfb-run``) when no ``DISPLAY`` is set, else with off-screen render windows. ParaView is not a
Python dependency of pardem; without ``pvpython`` this says in one line how to get it. The picture
is written by ParaView's own Python, so the environment's ``PYTHONPATH``/``PYTHONHOME`` (which may
point at pardem's virtual environment) is not passed on.
"""
from __future__ import annotations

import os
import shutil
import subprocess
import sys

SCRIPT = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "scripts", "paraview_view.py")
# -noreset: a server that resets when its last client leaves refuses the render window's own
# connection, which ParaView opens right after closing a first one
XVFB = ["xvfb-run", "-a", "-s", "-screen 0 1920x1440x24 -noreset"]


class ViewError(ValueError):
    """Bad input or a missing tool: one line naming what is missing and how to get it."""


def xdmf_of(run: str) -> str:
    """The ``output.xdmf`` of run directory ``run`` (or ``run`` itself when it is an .xdmf file)."""
    path = os.path.join(run, "output.xdmf") if os.path.isdir(run) else run
    if not os.path.isfile(path):
        raise ViewError(f"{path}: no such file (a run writes output.xdmf when output.snapshot_interval > 0; "
                        f"silo presets write it during the discharge)")
    return path


def view_command(run: str, options: list[str]) -> list[str]:
    """The command line that draws the pictures of ``run`` with the script's ``options``."""
    xdmf_of(run)
    pvpython = shutil.which("pvpython")
    if pvpython is None:
        raise ViewError("pardem view needs ParaView's pvpython, which is not installed: apt-get install paraview "
                        "(and xvfb on a machine without a display), or put a ParaView's bin/ on PATH")
    if not os.path.isfile(SCRIPT):
        raise ViewError(f"{SCRIPT}: not found (pardem view needs the scripts/ folder of a source checkout)")
    if os.environ.get("DISPLAY"):
        return [pvpython, "--force-offscreen-rendering", SCRIPT, run] + options
    if shutil.which(XVFB[0]) is not None:
        return XVFB + [pvpython, SCRIPT, run] + options
    return [pvpython, "--force-offscreen-rendering", SCRIPT, run] + options   # EGL / OSMesa builds


def run_view(run: str, options: list[str]) -> int:
    """Draw the pictures; returns the exit status (2 with one line on stderr for bad input)."""
    try:
        cmd = view_command(run, options)
    except ViewError as exc:
        print(f"pardem: error: {exc}", file=sys.stderr, flush=True)
        return 2
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME")}
    proc = subprocess.run(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("paraview_view:")]
    for ln in lines:
        print(f"pardem: view: {ln[len('paraview_view: '):]}", flush=True)
    if proc.returncode != 0 or not lines:
        errors = [ln for ln in proc.stderr.splitlines() if ln.startswith("paraview_view: error:")]
        if errors:
            print(f"pardem: error: {errors[-1][len('paraview_view: error: '):]}", file=sys.stderr, flush=True)
            return 2
        tail = "\n".join(proc.stderr.strip().splitlines()[-15:])
        hint = "" if os.environ.get("DISPLAY") or shutil.which(XVFB[0]) else \
            " (no DISPLAY and no xvfb-run: apt-get install xvfb)"
        print(f"pardem: error: ParaView failed (exit status {proc.returncode}){hint}: {' '.join(cmd)}\n{tail}",
              file=sys.stderr, flush=True)
        return 1
    return 0
