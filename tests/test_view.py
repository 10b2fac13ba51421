"""``pardem view``: ParaView pictures of a run (scripts/paraview_view.py under pvpython)."""
from __future__ import annotations

import os
import shutil

import numpy as np
import pytest

from pardem.cli import main

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _no_renderer_reason():
    if shutil.which("pvpython") is None:
        return "pvpython not installed (apt-get install paraview)"
    if not os.environ.get("DISPLAY") and shutil.which("xvfb-run") is None:
        return "no display and no xvfb-run (apt-get install xvfb)"
    return None


def test_view_without_pvpython_says_how_to_get_it(tmp_path, monkeypatch, capsys):
    (tmp_path / "output.xdmf").write_text("<Xdmf/>")
    real_which = shutil.which
    monkeypatch.setattr(shutil, "which", lambda name, *a, **k: None if name == "pvpython" else real_which(name, *a, **k))
    assert main(["view", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "pvpython" in err[0] and "apt-get install paraview" in err[0]


def test_view_refuses_a_directory_without_snapshots(tmp_path, capsys):
    assert main(["view", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "output.xdmf" in err[0] and "snapshot_interval" in err[0]


@pytest.mark.skipif(_no_renderer_reason() is not None, reason=str(_no_renderer_reason()))
def test_view_writes_a_picture_of_the_spheres(tmp_path):
    import matplotlib.image
    out = tmp_path / "run"
    assert main(["run", os.path.join(ROOT, "tests", "data", "compaction_small.toml"), "--out", str(out),
                 "--steps", "20", "--set", "output.snapshot_interval=10"]) == 0
    png = tmp_path / "pictures" / "last.png"
    assert main(["view", str(out), "--snapshot", "-1", "--out", str(png), "--size", "400", "300"]) == 0
    img = matplotlib.image.imread(str(png))[:, :, :3]
    assert img.shape[:2] == (300, 400)
    colours = np.unique((img * 255).astype(np.uint8).reshape(-1, 3), axis=0)
    not_background = np.any(img < 0.97, axis=2).mean()
    assert len(colours) > 50, f"{len(colours)} colours: a flat picture"
    assert not_background > 0.1, f"only {not_background:.1%} of the picture is not background"
    # the bodies fall at 0.6 m/s from rest: some are drawn in colours of the speed scale, not in grey
    saturation = img.max(axis=2) - img.min(axis=2)
    assert (saturation > 0.3).mean() > 0.05
