"""Snapshot output (issue 5): HDF5 layout, collective and part-file writers, reader, XDMF, inspect."""
import os
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import h5py
import numpy as np
import pytest

from pardem.contact.models import eepa_row
from pardem.engine import Simulation
from pardem.insertion import BoxRegion, insert_random
from pardem.particles.shapes import paired_sphere_template, sphere_template, world_spheres
from pardem.walls.walls import ConstantVelocity, Wall

ROOT = Path(__file__).resolve().parents[1]
D = 1e-3
STEPS = 600


def mixed_scene(n_bodies=240, domain=None, box=(0.012, 0.012, 0.014), top=0.4, seed=7):
    """Paired-sphere clumps and single spheres (two radii) with EEPA adhesion, periodic in x and y,
    a floor and a descending platen; bodies in the lower ``top`` fraction of the box."""
    lx, ly, lz = box
    sim = Simulation([0, 0, 0], [lx, ly, lz], periodic=(True, True, False), domain=domain, seed=1)
    sim.add_material("p", 2500.0)
    sim.add_material("w", 7800.0)
    sim.set_contact("p", "p", eepa_row(1000.0, 3500.0, -0.001, 0.0, mu=0.5, mu_roll=0.001))
    sim.set_contact("p", "w", eepa_row(1000.0, 3500.0, 0.0, 0.0, mu=0.3))
    sim.add_wall(Wall("floor", "plane", "w", point=(0, 0, 0), normal=(0, 0, 1)))
    sim.add_wall(Wall("top", "plane", "w", point=(0, 0, lz - 0.0005), normal=(0, 0, -1),
                      motion=ConstantVelocity((0, 0, -0.3))))
    rng = np.random.default_rng(seed)
    region = BoxRegion((0, 0, 0.0005), (lx, ly, 0.0005 + (lz - 0.002) * top))
    pos, rad = np.zeros((0, 3)), np.zeros(0)
    for tmpl, n, scales in ((paired_sphere_template(D), n_bodies // 2, None),
                            (sphere_template(0.45 * D, name="sphere"), n_bodies - n_bodies // 2,
                             rng.uniform(0.9, 1.1, n_bodies - n_bodies // 2))):
        com, quat = insert_random(rng, region, tmpl, n, existing_pos=pos, existing_radius=rad, scales=scales)
        p, r, _ = world_spheres(tmpl, com, quat, scales)
        pos, rad = np.concatenate([pos, p]), np.concatenate([rad, r])
        sim.add_bodies(tmpl, "p", com, quat=quat, vel=[0, 0, -0.5], scales=scales)
    sim.set_time_step(fraction=0.2)
    return sim


def expected(sim) -> dict:
    """What read_snapshot must return for the bodies this rank owns, from the engine's arrays."""
    n, m = sim.n_bodies, sim.n_elem_owned
    order = np.argsort(sim.body_gid[:n])
    ne = sim.body_n_elem[:n]
    first = np.cumsum(ne) - ne
    radius = np.where(ne == 1, sim.elem_radius[first], np.cbrt(3 * sim.body_volume[:n] / (4 * np.pi)))
    out = {"id": sim.body_gid[:n], "position": sim.body_pos[:n], "velocity": sim.body_vel[:n],
           "angular_velocity": sim.body_omega[:n], "orientation": sim.body_quat[:n], "radius": radius,
           "template": sim.body_template[:n], "force": sim.body_force[:n]}
    out = {k: v[order] for k, v in out.items()}
    clump = ne[sim.elem_body[:m]] > 1
    eid = sim.elem_gid[:m][clump]
    o = np.argsort(eid)
    out.update({"spheres/id": eid[o], "spheres/body_id": sim.body_gid[sim.elem_body[:m][clump]][o],
                "spheres/position": sim.elem_pos[:m][clump][o], "spheres/radius": sim.elem_radius[:m][clump][o]})
    v = sim.verlet
    sel = (v.pair_i < m) & (sim.pair_overlap > 0)
    o = np.lexsort((v.key_j[sel], v.key_i[sel]))
    out.update({"contacts/i": v.key_i[sel][o], "contacts/j": v.key_j[sel][o],
                "contacts/normal_force": sim.pair_fn[sel][o], "contacts/overlap": sim.pair_overlap[sel][o],
                "contacts/plastic_overlap": sim.pair_history[sel, 3][o]})
    return out


def assert_snapshot_equal(got, want, what=""):
    """Bitwise equality of every array of ``want`` (the engine is rank invariant)."""
    assert set(want) <= set(got), set(want) - set(got)
    for k in want:
        assert got[k].shape == want[k].shape, f"{what}{k}: shape {got[k].shape} != {want[k].shape}"
        assert got[k].dtype == want[k].dtype or k == "template", f"{what}{k}: dtype {got[k].dtype}"
        assert np.array_equal(got[k], want[k]), f"{what}{k} differs"


def check_xdmf(xdmf_path, n_snapshots=None):
    """Every HDF5 reference of the sidecar resolves, with the shape its Dimensions say."""
    tree = ET.parse(xdmf_path)
    root = tree.getroot()
    assert root.tag == "Xdmf" and root.get("Version") == "3.0"
    domain = root.find("Domain")
    collections = domain.findall("Grid")
    assert collections[0].get("Name") == "bodies"
    refs = 0
    times = []
    for coll in collections:
        assert coll.get("GridType") == "Collection" and coll.get("CollectionType") == "Temporal"
        for grid in coll.findall("Grid"):
            times.append(float(grid.find("Time").get("Value")))
            topo = grid.find("Topology")
            assert topo.get("TopologyType") == "Polyvertex"
            n = int(topo.get("NumberOfElements"))
            assert grid.find("Geometry").get("GeometryType") == "XYZ"
            names = {a.get("Name"): a.get("AttributeType") for a in grid.findall("Attribute")}
            assert {"radius", "id"} <= set(names)
            if coll.get("Name") == "bodies":
                assert names["velocity"] == "Vector"
            for item in grid.iter("DataItem"):
                fname, dpath = item.text.strip().split(":", 1)
                dims = tuple(int(x) for x in item.get("Dimensions").split())
                assert dims[0] == n
                with h5py.File(Path(xdmf_path).parent / fname, "r") as f:
                    d = f[dpath]
                    assert d.shape == dims, f"{dpath}: {d.shape} != {dims}"
                    assert int(item.get("Precision")) == d.dtype.itemsize
                    assert item.get("NumberType") == {"f": "Float", "i": "Int", "u": "UInt"}[d.dtype.kind]
                    assert np.isfinite(d[...]).all()
                refs += 1
    if n_snapshots is not None:
        assert len(collections[0].findall("Grid")) == n_snapshots
    assert refs > 0
    return times


# ------------------------------------------------------------------ serial
@pytest.fixture(scope="module")
def serial_file(tmp_path_factory):
    from pardem.io import SnapshotWriter, sim_series
    path = tmp_path_factory.mktemp("io") / "run.h5"
    sim = mixed_scene()
    w = SnapshotWriter(path, sim, contacts=True)
    sim.setup()
    w.write_snapshot(sim)
    w.append_series("log", sim_series(sim, stage="fill"))
    sim.run(steps=STEPS)
    states = [None, expected(sim)]
    w.write_snapshot(sim)
    w.append_series("log", sim_series(sim, stage="compress"))
    return path, sim, w, states


def test_serial_round_trip_sorted_by_id(serial_file):
    from pardem.io import list_snapshots, read_snapshot
    path, sim, w, states = serial_file
    assert w.kind == "serial" and w.count == 2
    snap = read_snapshot(path)
    assert int(snap["index"]) == 1 and int(snap["step"]) == STEPS and float(snap["time"]) == sim.time
    want = states[1]
    assert_snapshot_equal(snap, want)
    assert np.all(np.diff(snap["id"]) > 0)
    assert (snap["template"] == 0).sum() == 120 and set(np.unique(snap["template"])) == {0, 1}
    # spheres: the radius of the (scaled) sphere; clumps: the template's equivalent radius
    sph = snap["template"] == 1
    assert np.all((snap["radius"][sph] > 0.9 * 0.45 * D) & (snap["radius"][sph] < 1.1 * 0.45 * D))
    assert len(np.unique(snap["radius"][sph])) > 100
    np.testing.assert_allclose(snap["radius"][~sph], sim.templates[0].equivalent_radius, rtol=1e-14)
    assert snap["spheres/id"].shape == (240,)
    assert len(want["contacts/i"]) > 0 and (snap["contacts/plastic_overlap"] > 0).any()
    with h5py.File(path, "r") as f:                          # rows are in id order in the file itself
        assert np.all(np.diff(f["snapshots/000001/id"][...]) > 0)
        assert f.attrs["format_version"] == 1 and f.attrs["writer"] == "serial"
        assert list(f["templates"]) == ["0", "1"] and f["templates/0"].attrs["name"] == "paired"
        np.testing.assert_array_equal(f["templates/1/radii"][...], [0.45 * D])
        assert f["snapshots/000001/position"].attrs["units"] == "m"
    first = read_snapshot(path, 0)
    assert int(first["step"]) == 0 and first["id"].shape == (240,)
    assert read_snapshot(path, -2)["step"] == 0
    snaps = list_snapshots(path)
    assert [(e["index"], e["step"], e["bodies"], e["spheres"]) for e in snaps] == [(0, 0, 240, 240), (1, STEPS, 240, 240)]
    assert snaps[1]["contacts"] == len(want["contacts/i"])
    with pytest.raises(IndexError, match="no snapshot 5"):
        read_snapshot(path, 5)


def test_series_columns_and_types(serial_file, tmp_path):
    from pardem.io import SnapshotWriter, read_series
    path, sim, _, _ = serial_file
    s = read_series(path, "log")
    assert list(s["stage"]) == ["fill", "compress"]
    np.testing.assert_array_equal(s["step"], [0, STEPS])
    assert s["time"][1] == sim.time and s["top_fz"][1] == sim.wall_force[1, 2]
    assert s["bodies"].dtype == np.int64 and s["kinetic_energy"].dtype == np.float64
    w = SnapshotWriter(tmp_path / "series.h5", sim)
    w.append_series("a", {"x": 1.0, "n": 2})
    w.append_series("a", {"x": 3, "flag": True})        # int into a float column; a new column
    w.append_series("a", {"n": 5, "label": "héllo"})
    a = read_series(tmp_path / "series.h5", "a")
    np.testing.assert_array_equal(a["x"], [1.0, 3.0, np.nan])
    np.testing.assert_array_equal(a["n"], [2, 0, 5])
    np.testing.assert_array_equal(a["flag"], [False, True, False])
    assert list(a["label"]) == ["", "", "héllo"]
    with pytest.raises(TypeError, match="does not fit"):
        w.append_series("a", {"n": 1.5})
    with pytest.raises(TypeError, match="scalars"):
        w.append_series("a", {"v": [1, 2, 3]})
    with pytest.raises(ValueError, match="without '/'"):
        w.append_series("a/b", {"v": 1})
    with pytest.raises(KeyError, match="no series 'b'"):
        read_series(tmp_path / "series.h5", "b")


def test_xdmf_references_resolve(serial_file):
    path, sim, w, _ = serial_file
    assert w.xdmf_path == str(path.with_suffix(".xdmf"))
    times = check_xdmf(w.xdmf_path, n_snapshots=2)
    assert times == [0.0, sim.time, 0.0, sim.time]          # bodies, then the clump spheres
    root = ET.parse(w.xdmf_path).getroot()
    assert [g.get("Name") for g in root.find("Domain").findall("Grid")] == ["bodies", "clump_spheres"]


def test_append_mode_continues_numbering(tmp_path):
    from pardem.io import SnapshotWriter, list_snapshots
    sim = mixed_scene(40)
    sim.setup()
    path = tmp_path / "a.h5"
    SnapshotWriter(path, sim).write_snapshot()
    sim.run(steps=20)
    w = SnapshotWriter(path, sim, mode="a")
    assert w.write_snapshot() == 1
    assert [e["step"] for e in list_snapshots(path)] == [0, 20]
    check_xdmf(w.xdmf_path, n_snapshots=2)
    w = SnapshotWriter(path, sim)                            # "w" starts over
    assert w.write_snapshot() == 0 and len(list_snapshots(path)) == 1


def test_inspect_command(serial_file):
    path, sim, _, _ = serial_file
    r = subprocess.run([sys.executable, "-m", "pardem.cli", "inspect", str(path)], capture_output=True,
                       text=True, cwd=ROOT, timeout=300)
    assert r.returncode == 0, r.stderr
    out = r.stdout
    assert "format_version = 1" in out and "writer = serial" in out
    assert "snapshots: 2" in out and "series: 1" in out
    rows = [line.split() for line in out.splitlines() if line.strip().startswith(("0 ", "1 "))]
    assert ["1", f"{sim.time:.6g}", str(STEPS), "240", "240"] == rows[-1][:5]
    assert "log: 2 rows; columns:" in out and "stage" in out and "top_fz" in out
    assert "0: paired" in out and "1: sphere" in out
    bad = subprocess.run([sys.executable, "-m", "pardem.cli", "inspect", str(path.parent / "none.h5")],
                         capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert bad.returncode == 2 and "pardem: error:" in bad.stderr and "none.h5" in bad.stderr


def test_write_before_setup_on_one_rank_and_empty_scene(tmp_path):
    from pardem.io import SnapshotWriter, read_snapshot
    sim = mixed_scene(20)
    w = SnapshotWriter(tmp_path / "e.h5", sim, contacts=True)
    w.write_snapshot()                                       # no pair list yet: no contacts
    snap = read_snapshot(tmp_path / "e.h5")
    assert snap["id"].shape == (20,) and snap["contacts/i"].shape == (0,)
    empty = Simulation([0, 0, 0], [1, 1, 1])
    w = SnapshotWriter(tmp_path / "empty.h5", empty)
    w.write_snapshot()
    snap = read_snapshot(tmp_path / "empty.h5")
    assert snap["position"].shape == (0, 3) and snap["spheres/radius"].shape == (0,)


# ------------------------------------------------------------------ MPI
def _parallel_and_reference(n_bodies=240, steps=STEPS, top=0.4, **domain_kw):
    from mpi4py import MPI
    from pardem.decomposition.domain import MPIDomain
    par = mixed_scene(n_bodies, domain=MPIDomain(MPI.COMM_WORLD, **domain_kw), top=top)
    par.run(steps=steps)
    ser = mixed_scene(n_bodies, top=top)    # the same scene on one rank, computed by every rank
    ser.run(steps=steps)
    return par, ser


@pytest.mark.mpi(n=2, timeout=600)
def test_collective_write_matches_serial_run(mpi_tmp_path):
    import h5py as _h5py
    from mpi4py import MPI
    from pardem.io import SnapshotWriter, list_snapshots, read_series, read_snapshot, sim_series
    assert _h5py.get_config().mpi
    comm = MPI.COMM_WORLD
    par, ser = _parallel_and_reference()
    assert min(comm.allgather(par.n_bodies)) > 0
    want = expected(ser)
    results = {}
    for strategy in ("auto", "runs", "points", "redistribute"):
        path = mpi_tmp_path / f"par_{strategy}.h5"
        w = SnapshotWriter(path, par, contacts=True, body_rows=strategy)
        assert w.kind == "mpio"
        w.write_snapshot()
        w.append_series("log", sim_series(par, stage="compress"))
        results[strategy] = w.last_strategy
        comm.Barrier()
        got = read_snapshot(path)                 # every rank reads the whole file (serial driver)
        assert_snapshot_equal(got, want, what=f"{strategy}: ")
        with h5py.File(path, "r") as f:
            assert np.array_equal(f["snapshots/000000/id"][...], want["id"])   # id order in the file
            assert f.attrs["writer"] == "mpio" and f.attrs["ranks"] == 2
        assert list_snapshots(path)[0]["contacts"] == len(want["contacts/i"]) == ser.contacts
        s = read_series(path, "log")
        assert list(s["stage"]) == ["compress"] and s["time"][0] == ser.time and s["contacts"][0] == ser.contacts
        if comm.rank == 0:
            check_xdmf(w.xdmf_path, n_snapshots=1)
        comm.Barrier()
    from pardem.io.snapshot import RUNS_LIMIT, global_rows, row_runs
    rows, total = global_rows(comm, par.body_gid[:par.n_bodies])
    assert total == 240 and np.array_equal(np.sort(np.concatenate(comm.allgather(rows))), np.arange(240))
    max_runs = comm.allreduce(len(row_runs(rows)[0]), op=MPI.MAX)
    assert max_runs > 10                          # ownership is spatial, ids follow insertion: scattered rows
    assert results["auto"] == ("runs" if max_runs <= RUNS_LIMIT else "redistribute")


@pytest.mark.mpi(n=2, timeout=600)
def test_part_files_and_virtual_datasets_match_serial_run(mpi_tmp_path, monkeypatch, capsys):
    from mpi4py import MPI
    from pardem.io import SnapshotWriter, list_snapshots, read_series, read_snapshot, sim_series
    comm = MPI.COMM_WORLD
    monkeypatch.setenv("PARDEM_NO_PARALLEL_HDF5", "1")
    par, ser = _parallel_and_reference()
    path = mpi_tmp_path / "parts.h5"
    w = SnapshotWriter(path, par, contacts=True)
    assert w.kind == "parts"
    err = capsys.readouterr().err
    if comm.rank == 0:
        assert err.count("pardem: warning: snapshots:") == 1 and "PARDEM_NO_PARALLEL_HDF5" in err
        assert "parts.rank<k>.h5" in err
    w.write_snapshot()
    w.append_series("log", sim_series(par, stage="compress"))
    comm.Barrier()
    want = expected(ser)
    got = read_snapshot(path)
    assert_snapshot_equal(got, want)
    assert [os.path.exists(mpi_tmp_path / f"parts.rank{r}.h5") for r in range(2)] == [True, True]
    with h5py.File(path, "r") as f:
        assert f.attrs["writer"] == "parts" and f.attrs["body_order"] == "rank_block"
        assert f["snapshots/000000/position"].is_virtual
        raw = f["snapshots/000000/id"][...]
    with h5py.File(mpi_tmp_path / f"parts.rank{comm.rank}.h5", "r") as f:
        mine = f["snapshots/000000/id"][...]
        assert np.array_equal(mine, np.sort(par.body_gid[:par.n_bodies]))
    counts = comm.allgather(len(mine))
    assert np.array_equal(raw[:counts[0]], comm.bcast(mine if comm.rank == 0 else None))   # rank-block order
    assert list_snapshots(path)[0]["bodies"] == 240
    assert read_series(path, "log")["step"][0] == ser.step_count
    if comm.rank == 0:
        check_xdmf(w.xdmf_path, n_snapshots=1)
    comm.Barrier()
    if comm.rank == 0:                             # a missing part file is refused, not read as zeros
        os.rename(mpi_tmp_path / "parts.rank1.h5", mpi_tmp_path / "moved.h5")
        with pytest.raises(ValueError, match="parts.rank1.h5 .* is missing"):
            read_snapshot(path)
        os.rename(mpi_tmp_path / "moved.h5", mpi_tmp_path / "parts.rank1.h5")
    comm.Barrier()


@pytest.mark.mpi(n=2, timeout=600)
def test_a_rank_without_bodies(mpi_tmp_path):
    """Bodies only in the lower half, no load balancing: rank 1 owns nothing yet writes collectively."""
    from mpi4py import MPI
    from pardem.io import SnapshotWriter, read_snapshot
    comm = MPI.COMM_WORLD
    par, ser = _parallel_and_reference(60, steps=20, top=0.4, balance_every=0, grid=(1, 1, 2))
    counts = comm.allgather(par.n_bodies)
    assert counts[1] == 0 and counts[0] == 60
    want = expected(ser)
    for parallel in (None, False):
        path = mpi_tmp_path / f"lower_{parallel}.h5"
        w = SnapshotWriter(path, par, contacts=True, parallel=parallel)
        w.write_snapshot()
        w.write_snapshot()
        comm.Barrier()
        assert_snapshot_equal(read_snapshot(path), want, what=f"{w.kind}: ")
        comm.Barrier()
