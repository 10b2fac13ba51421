"""The contact laws added as plug-ins (issue 21): JKR, DMT and the linear-plastic adhesive law.

Each is one module of pardem/contact/laws/ plus one registry line. Checked here against their
analytic relations through the curve driver (``pardem.contact.curve``, what ``pardem curve`` runs),
their one-line refusals of bad parameters (from the declarations), and, for JKR, a two-sphere scene in
which the neck acts beyond contact in the pair loop (docs/physics.md §2.8-§2.10)."""
import copy
import csv
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from pardem import config, scaling
from pardem.contact.curve import drive_contact, overlap_path
from pardem.contact.laws import BY_NAME, dmt, jkr, linear_plastic
from pardem.contact.laws.base import P_ESTAR
from pardem.contact.laws.dmt import dmt_row
from pardem.contact.laws.jkr import jkr_row
from pardem.contact.laws.linear_plastic import linear_plastic_row

ROOT = Path(__file__).resolve().parents[1]

E_STAR = 1.0e7          # Pa
G_STAR = 4.0e6          # Pa
W = 0.05                # J/m²
R = 1.0e-3              # m (R*)


def _jkr_overlap(a):
    """δ(a) = a²/R* − √(2πWa/E*) (m) and F(a) = 4E*a³/(3R*) − √(8πWE*a³) (N), the JKR relations."""
    delta = a * a / R - np.sqrt(2 * math.pi * W * a / E_STAR)
    force = 4 * E_STAR * a**3 / (3 * R) - np.sqrt(8 * math.pi * W * E_STAR * a**3)
    return delta, force


A_BREAK = (math.pi * W * R**2 / (8 * E_STAR)) ** (1 / 3)         # contact radius where the neck breaks
A_PULL_OFF = (9 * math.pi * W * R**2 / (8 * E_STAR)) ** (1 / 3)  # contact radius of the largest tension
DELTA_C = -0.75 * (math.pi**2 * W**2 * R / E_STAR**2) ** (1 / 3)


def test_jkr_force_overlap_follows_the_analytic_curve_down_to_separation():
    row = jkr_row(E_STAR, G_STAR, W)
    a = np.linspace(4 * A_PULL_OFF, 1.0001 * A_BREAK, 400)
    delta, force = _jkr_overlap(a)
    assert delta[0] > 0 > delta[-1] and np.all(np.diff(delta) < 0)    # unloading, into the neck
    curve = drive_contact(row, np.concatenate([[0.0], delta]), r_eff=R)
    got = curve["force"][1:]
    np.testing.assert_allclose(got, force, rtol=0, atol=1e-9 * math.pi * W * R)
    # the analytic checkpoints: separation overlap, force at separation -5/6 πWR*
    np.testing.assert_allclose(_jkr_overlap(A_BREAK)[0], DELTA_C, rtol=1e-12)
    np.testing.assert_allclose(_jkr_overlap(A_BREAK)[1], -5 / 6 * math.pi * W * R, rtol=1e-12)


def test_jkr_pull_off_force_and_hysteresis():
    row = jkr_row(E_STAR, G_STAR, W)
    pull_off = -1.5 * math.pi * W * R
    d_pull_off = -A_PULL_OFF**2 / (3 * R)
    curve = drive_contact(row, [1e-6, d_pull_off], r_eff=R)
    np.testing.assert_allclose(curve["force"][1], pull_off, rtol=1e-9)
    # the most tensile force along an unloading path through the neck is the pull-off force
    path = overlap_path([2e-6, DELTA_C * (1 + 1e-9)], 4000)
    f = drive_contact(row, path, r_eff=R)["force"]
    assert f.min() >= pull_off * (1 + 1e-9) and f.min() == pytest.approx(pull_off, rel=1e-6)
    # breaks just below δ_c; approaching again it exerts nothing until the spheres touch (δ > 0),
    # and at touching it snaps to -4/3 πWR* (a = (2πWR*²/E*)^{1/3})
    path = [1e-6, 0.999 * DELTA_C, 1.001 * DELTA_C, 0.5 * DELTA_C, -1e-12, 1e-15]
    curve = drive_contact(row, path, r_eff=R)
    assert curve["force"][1] < 0 and curve["force"][2] == 0 and curve["force"][3] == 0 and curve["force"][4] == 0
    np.testing.assert_allclose(curve["force"][5], -4 / 3 * math.pi * W * R, rtol=1e-6)


def test_dmt_pull_off_is_two_pi_w_r_and_acts_only_in_contact():
    row = dmt_row(E_STAR, G_STAR, W)
    d = np.array([1e-15, 1e-7, 1e-6, 3e-6, 0.0, -1e-7])
    f = drive_contact(row, d, r_eff=R)["force"]
    np.testing.assert_allclose(f[0], -2 * math.pi * W * R, rtol=1e-9)
    hertz = 4 / 3 * E_STAR * math.sqrt(R) * d[1:4] ** 1.5
    np.testing.assert_allclose(f[1:4], hertz - 2 * math.pi * W * R, rtol=1e-12)
    assert f[4] == 0 and f[5] == 0


K1, K2, KC, PHI_F = 1.0e4, 5.0e4, 2.0e3, 0.05
D_STAR = K2 / (K2 - K1) * PHI_F * 2 * R            # plastic limit δ* (m)


def _k2_after(d_max):
    return K1 + (K2 - K1) * min(d_max / D_STAR, 1.0)


def test_linear_plastic_load_unload_curve_and_energy_per_cycle():
    row = linear_plastic_row(K1, K2, KC, PHI_F)
    d_max = 0.4 * D_STAR
    path = overlap_path([0.0, d_max, 0.0], 2000)
    curve = drive_contact(row, path, r_eff=R)
    d, f, br = curve["overlap"], curve["force"], curve["branch"]
    load = np.arange(len(d)) <= 2000
    np.testing.assert_allclose(f[load][1:], K1 * d[load][1:], rtol=1e-12)
    k2 = _k2_after(d_max)
    d0 = (1 - K1 / k2) * d_max
    d_min = (k2 - K1) / (k2 + KC) * d_max          # where the unloading line meets -kc δ
    unl = ~load & (d > d_min) & (d > 0)
    adh = ~load & (d < d_min) & (d > 0)
    np.testing.assert_allclose(f[unl], k2 * (d[unl] - d0), rtol=1e-12, atol=1e-12 * K1 * d_max)
    np.testing.assert_allclose(f[adh], -KC * d[adh], rtol=1e-12)
    assert (br[unl] == 1).all() and (br[adh] == 2).all()
    np.testing.assert_allclose(curve["plastic_overlap"][unl], d0, rtol=1e-12)
    # work of one load-unload cycle, ∮ f dδ: triangle under k1 minus the return path
    analytic = 0.5 * K1 * d_max**2 - (0.5 * k2 * (d_max - d0) ** 2 - 0.5 * k2 * (d_min - d0) ** 2
                                      - 0.5 * KC * d_min**2)
    dissipated = -np.sum(0.5 * (f[1:] + f[:-1]) * np.diff(d))
    dissipated = -dissipated
    assert dissipated == pytest.approx(analytic, rel=1e-4)
    # the plasticity grows with the preload: pressed past δ*, the contact unloads with the full k2
    curve = drive_contact(row, [2 * D_STAR, 1.9 * D_STAR], r_eff=R)
    np.testing.assert_allclose(curve["force"][0], K2 * (2 * D_STAR - (1 - K1 / K2) * D_STAR), rtol=1e-12)
    np.testing.assert_allclose(curve["force"][0] - curve["force"][1], K2 * 0.1 * D_STAR, rtol=1e-9)


def test_linear_plastic_reloads_from_the_adhesive_branch_on_a_line_through_the_point():
    row = linear_plastic_row(K1, K2, KC, PHI_F)
    d_max = 0.4 * D_STAR
    d_adh = 0.2 * (_k2_after(d_max) - K1) / (_k2_after(d_max) + KC) * d_max    # well on the adhesive branch
    step = 1e-4 * d_adh
    curve = drive_contact(row, [d_max, d_adh, d_adh + step], r_eff=R)
    f = curve["force"]
    assert curve["branch"][1] == 2 and curve["branch"][2] == 1
    # continuous at the turn: the new unloading line passes through (δ, -kc δ), with the slope of
    # its (lowered) δ_max
    assert abs(f[2] - f[1]) < 1e-3 * KC * d_adh
    assert f[1] == pytest.approx(-KC * d_adh, rel=1e-12)


def test_curve_command_runs_the_new_laws(tmp_path):
    out = tmp_path / "jkr.csv"
    r = subprocess.run([sys.executable, "-m", "pardem.cli", "curve", "--model", "jkr", f"E_star={E_STAR}",
                        f"G_star={G_STAR}", f"work_of_adhesion={W}", f"r_eff={R}",
                        "--path", f"2e-6,{DELTA_C * (1 + 1e-9)}", "--points", "2000", "--out", str(out)],
                       capture_output=True, text=True, cwd=ROOT, timeout=600)
    assert r.returncode == 0, r.stderr
    with open(out) as fh:
        force = np.array([float(rec["force"]) for rec in csv.DictReader(fh)])
    assert force.min() == pytest.approx(-1.5 * math.pi * W * R, rel=1e-5)
    r = subprocess.run([sys.executable, "-m", "pardem.cli", "curve", "--model", "linear_plastic", "k1=1000",
                        "k2=800", "--path", "0,1e-5", "--out", str(tmp_path / "c.csv")],
                       capture_output=True, text=True, cwd=ROOT, timeout=600)
    assert r.returncode == 2 and r.stderr.strip().count("\n") == 0 and "k2" in r.stderr and "k1" in r.stderr


RAW = {"domain": {"lo": [0, 0, 0], "hi": [0.01, 0.01, 0.01]},
       "materials": {"p": {"density": 2500.0, "youngs_modulus": 1e7, "poisson_ratio": 0.3}},
       "species": {"g": {"shape": "sphere", "radius": 0.0005, "material": "p"}}}
ENTRIES = {"jkr": {"work_of_adhesion": 0.05}, "dmt": {"work_of_adhesion": 0.05},
           "linear_plastic": {"k1": 1e3, "k2": 3e3, "kc": 100.0}}


@pytest.mark.parametrize("name", sorted(ENTRIES))
def test_bad_parameters_are_refused_with_one_line(name):
    law = BY_NAME[name]
    good = copy.deepcopy(RAW)
    good["contacts"] = [{"materials": ["p", "p"], "model": name, **ENTRIES[name]}]
    config.validate(copy.deepcopy(good))
    bad_values = {">0": 0.0, ">=0": -1.0, "<=0": 1.0}
    checked = 0
    for p in law.params:
        for value in ([bad_values[p.rule]] if p.rule in bad_values else ["sticky"] if isinstance(p.rule, tuple)
                      else []):
            raw = copy.deepcopy(good)
            raw["contacts"][0][p.name] = value
            with pytest.raises(config.ConfigError) as exc:
                config.validate(raw)
            msg = str(exc.value)
            assert msg.startswith(f"contacts[0].{p.name}") and "\n" not in msg, msg
            checked += 1
    assert checked >= 2
    for p in law.params:
        if p.default is config.REQ or getattr(p.default, "__class__", None) is object:
            raw = copy.deepcopy(good)
            del raw["contacts"][0][p.name]
            with pytest.raises(config.ConfigError, match=rf"contacts\[0\]\.{p.name}"):
                config.validate(raw)


def test_linear_plastic_needs_k2_above_k1_and_work_of_adhesion_scales_as_s_to_p_minus_1():
    raw = copy.deepcopy(RAW)
    raw["contacts"] = [{"materials": ["p", "p"], "model": "linear_plastic", "k1": 1e3, "k2": 1e3}]
    with pytest.raises(config.ConfigError, match=r"^contacts\[0\]\.k2: must be > k1"):
        config.validate(raw)
    entry = {"model": "jkr", "work_of_adhesion": 0.05, "friction_limit": "adhesive"}
    out = scaling.scale_contact(entry, 4.0, 2.0, scale_stiffness=True, scale_adhesion=True)
    assert out["work_of_adhesion"] == pytest.approx(0.05 * 4.0)     # pull-off 2πWR*: × s^2 with R* × s


def _two_spheres(model, gap_speed, **entry):
    """Two spheres (R = 0.5 mm) touching at δ = 1 µm, pulled apart at ``gap_speed`` (m/s), no
    gravity, no damping, a skin (10 nm) far smaller than JKR's neck (~0.4 µm here)."""
    from pardem.scene import Scene
    raw = copy.deepcopy(RAW)
    raw["simulation"] = {"gravity": [0.0, 0.0, 0.0], "dt_fraction": 0.05, "skin": 1e-8,
                         "allow_initial_overlap": True}
    raw["contacts"] = [{"materials": ["p", "p"], "model": model, "restitution": 1.0, **entry}]
    raw["bodies"] = [{"species": "g", "positions": [[0.0045, 0.005, 0.005], [0.0055 - 1e-6, 0.005, 0.005]],
                      "velocities": [[-gap_speed / 2, 0, 0], [gap_speed / 2, 0, 0]]}]
    return Scene(config.validate(raw)).sim


def _gaps(sim, chunks, steps=10):
    """Surface gap (m, > 0 apart) and whether the pair acted, after each chunk of steps."""
    out = []
    for _ in range(chunks):
        sim.run(steps=steps)
        gap = float(np.linalg.norm(sim.body_pos[1] - sim.body_pos[0])) - 0.001
        out.append((gap, int(sim.acting_pairs().sum()), float(sim.pair_fn[0]) if sim.verlet.n else 0.0))
    return out


def test_jkr_neck_acts_beyond_contact_in_the_pair_loop():
    """Pulled apart slowly, the pair stays bound by its neck: it acts (tension) at gaps up to
    almost |δ_c|, far beyond the skin, so the pair list must reach that far (ContactLaw.reach).
    Faster, the neck breaks at δ_c and the spheres part. DMT at the slow speed never acts apart."""
    sim = _two_spheres("jkr", 0.008, work_of_adhesion=0.05)
    e_star = 1e7 / (2 * (1 - 0.3**2))                    # two like materials, ν = 0.3
    rows = _gaps(sim, 300)
    assert sim.params[0, P_ESTAR] == pytest.approx(e_star, rel=1e-12)
    assert sim.contact_reach == pytest.approx(0.75 * (math.pi**2 * 0.05**2 * 0.0005 / e_star**2) ** (1 / 3),
                                              rel=1e-12)
    dc = 0.75 * (math.pi**2 * 0.05**2 * 0.00025 / e_star**2) ** (1 / 3)    # R* = R/2
    apart = [(g, n, f) for g, n, f in rows if g > 0]
    assert max(g for g, _, _ in apart) > 0.5 * dc > 10 * 1e-8
    assert all(n == 1 and f < 0 for _, n, f in apart)              # the neck pulls, beyond contact
    assert max(g for g, _, _ in rows) < dc and rows[-1][1] == 1      # still bound at the end
    fast = _gaps(_two_spheres("jkr", 0.01, work_of_adhesion=0.05), 300)
    assert fast[-1][0] > dc and fast[-1][1] == 0                     # broken at δ_c, parted
    dmt = _gaps(_two_spheres("dmt", 0.008, work_of_adhesion=0.05), 300)
    assert all(n == 0 for g, n, _ in dmt if g >= 0)


def _law_energy_along(law, row, path, r_eff):
    """Work ∮ f dδ put in along ``path`` (trapezoid), energy the law says it dissipated, and the
    energy it stores at the end (the energy audit's terms, quasi-static: no dashpot)."""
    c = law.prepare(row)
    state, prev, f_prev, work, lost = 0.0, 0.0, 0.0, 0.0, 0.0
    for d in path:
        f, _, _, new, _ = law.normal(c, d, 0.0, 1.0, 1.0, r_eff, state)
        lost += law.normal_dissipation(c, d, d - prev, 0.0, 1.0, 1.0, r_eff, state, new)[1]
        work += 0.5 * (f + f_prev) * (d - prev)
        prev, f_prev, state = d, f, new
    return work, lost, law.stored_energy(c, path[-1], r_eff, state)[0], c, state


@pytest.mark.parametrize("name, row, overlaps", [
    ("jkr", jkr_row(E_STAR, G_STAR, W), np.linspace(3e-6, 0.99 * DELTA_C, 25)),
    ("dmt", dmt_row(E_STAR, G_STAR, W), np.linspace(1e-8, 3e-6, 25)),
    ("linear_plastic", linear_plastic_row(K1, K2, KC, PHI_F), np.linspace(1e-8, 1.5 * D_STAR, 25))])
def test_stored_energy_is_the_integral_of_the_force(name, row, overlaps):
    """The energy audit's stored energy: its δ-derivative at the contact's state is the spring force."""
    law = {"jkr": jkr, "dmt": dmt, "linear_plastic": linear_plastic}[name]          # the law's kernels
    c = law.prepare(row)
    state = {"jkr": 1.0, "dmt": 0.0, "linear_plastic": 2 * D_STAR}[name]
    h = 1e-11
    for d in overlaps:
        f, _, _, new, _ = law.normal(c, d, 0.0, 1.0, 1.0, R, state)
        slope = (law.stored_energy(c, d + h, R, new)[0] - law.stored_energy(c, d - h, R, new)[0]) / (2 * h)
        assert slope == pytest.approx(f, rel=1e-5, abs=1e-7 * math.pi * W * R)
    assert abs(law.stored_energy(c, 1e-15, R, 0.0)[0]) < 1e-15     # nothing stored at touching


def test_linear_plastic_cycle_energy_balance():
    """Over a load-unload-reload path the work put in is what the law dissipated plus what it stores."""
    row = linear_plastic_row(K1, K2, KC, PHI_F)
    path = overlap_path([0.0, 0.4 * D_STAR, 0.02 * D_STAR, 1.3 * D_STAR, 0.5 * D_STAR], 5000)[1:]
    work, lost, stored, _, _ = _law_energy_along(linear_plastic, row, path, R)
    assert lost > 0.3 * work
    assert work == pytest.approx(lost + stored, rel=1e-6)


NEW_ROWS = {
    "jkr": jkr_row(3e7, 1.2e7, 0.3, 0.5, mu=0.4, mu_roll=0.002),
    "dmt_coulomb": dmt_row(3e7, 1.2e7, 0.05, 0.5, mu=0.4, friction_limit="coulomb"),
    "linear_plastic": linear_plastic_row(2000.0, 8000.0, 400.0, 0.05, restitution=0.5, mu=0.5, mu_roll=0.005),
}


def _jostled_lattice(row, n_side=5, r=0.0005, seed=2, domain=None, speed=0.02, skin=None):
    """A periodic simple-cubic packing of spheres a little closer than touching, jittered, with
    random velocities: many contacts in every state after a few hundred steps (loading, unloading,
    adhesive branches; JKR necks stretched beyond contact)."""
    from pardem.engine import Simulation
    from pardem.particles.shapes import sphere_template
    rng = np.random.default_rng(seed)
    spacing = 2 * r * 0.999
    box = n_side * spacing
    sim = Simulation([0, 0, 0], [box] * 3, periodic=(True, True, True), gravity=(0, 0, 0), skin=skin, seed=1,
                     domain=domain)
    sim.add_material("p", 2500.0, 5e7, 0.3)
    sim.set_contact("p", "p", row)
    grid = (np.indices((n_side,) * 3).reshape(3, -1).T + 0.5) * spacing
    sim.add_bodies(sphere_template(r), "p", grid + rng.uniform(-0.004, 0.004, grid.shape) * r,
                   vel=rng.normal(0.0, speed, grid.shape))
    sim.set_time_step(fraction=0.1)
    return sim


@pytest.mark.parametrize("name", list(NEW_ROWS))
def test_hoisted_pair_loop_is_bitwise_the_generic_loop_for_the_new_laws(name):
    """tests/test_pair_fast_path.py's check on the new laws: the hoisted single-row loop and the
    per-row loop give the same bits (forces, torques, history, overlaps, normal forces, statistics)
    on a jostled packing, JKR's necks beyond contact included."""
    from pardem.contact.laws import selector
    from test_pair_fast_path import _evaluate
    sim = _jostled_lattice(NEW_ROWS[name])
    beyond = 0
    for _ in range(6):
        sim.run(steps=50)
        assert hasattr(sim._pair_law, "_fields")
        generic = _evaluate(sim, selector(list(sim.params), hoist=False))
        hoisted = _evaluate(sim, sim._pair_law)
        assert int(generic[5][1]) > 50
        for label, a, b in zip(("force", "torque", "history", "overlap", "fn", "stats"), generic, hoisted):
            assert np.array_equal(a, b), label
        beyond += int(np.sum((generic[3] <= 0) & (generic[4] != 0)))
    if name == "jkr":
        assert beyond > 0, "no JKR neck beyond contact was exercised"


@pytest.mark.mpi(n=2, timeout=600)
def test_jkr_rank_invariance_2_ranks():
    """A jostled JKR packing on 2 ranks is bitwise the 1-rank run: the necks beyond contact across
    the cut are seen through the ghost layer, which reaches the law's |δ_c| further."""
    from mpi4py import MPI
    from pardem.decomposition.domain import MPIDomain
    from test_decomposition import merged, state
    comm = MPI.COMM_WORLD
    row = jkr_row(1e6, 4e5, 0.3, 0.5, mu=0.4)        # soft: |δ_c| (~6 µm) above the skin (2 µm)
    kw = dict(n_side=6, seed=2, speed=0.3, skin=2e-6)
    par = _jostled_lattice(row, domain=MPIDomain(comm, balance_every=2), **kw)
    ser = _jostled_lattice(row, **kw)
    beyond = 0
    for _ in range(20):
        par.run(steps=20)
        ser.run(steps=20)
        beyond += int(np.sum(ser.acting_pairs() & (ser.pair_overlap <= 0)))
    a, b = merged(comm.allgather(state(par))), merged([state(ser)])
    for k in a:
        assert np.array_equal(a[k], b[k]), f"{k} differs between 2 ranks and 1 rank"
    assert par.contacts == ser.contacts and beyond > 20 and ser.rebuilds >= 5
    assert par.domain.halo >= 2 * 0.0005 + par.skin + par.contact_reach


def _jkr_scene_file(path, n_side=5, r=0.0005, seed=3):
    """A scene file of a jostled periodic JKR packing (soft: |δ_c| ≈ 5 µm, skin 2 µm), no gravity."""
    rng = np.random.default_rng(seed)
    spacing = 2 * r * 0.999
    box = n_side * spacing
    grid = (np.indices((n_side,) * 3).reshape(3, -1).T + 0.5) * spacing
    pos = grid + rng.uniform(-0.004, 0.004, grid.shape) * r
    vel = rng.normal(0.0, 0.3, grid.shape)
    rows = lambda a: "[" + ", ".join("[" + ", ".join(repr(float(x)) for x in p) + "]" for p in a) + "]"  # noqa: E731
    path.write_text(f"""
[simulation]
gravity = [0.0, 0.0, 0.0]
dt_fraction = 0.1
skin = 2e-6
seed = 5
allow_initial_overlap = true

[domain]
lo = [0.0, 0.0, 0.0]
hi = [{box!r}, {box!r}, {box!r}]
periodic = [true, true, true]

[materials.powder]
density = 2500.0
youngs_modulus = 2e6
poisson_ratio = 0.3

[[contacts]]
materials = ["powder", "powder"]
model = "jkr"
work_of_adhesion = 0.3
restitution = 0.5
mu = 0.4
mu_roll = 0.002

[species.grain]
shape = "sphere"
radius = {r!r}
material = "powder"

[[bodies]]
species = "grain"
positions = {rows(pos)}
velocities = {rows(vel)}
""")
    return path


def test_jkr_restart_on_two_ranks_is_bitwise(tmp_path):
    """A JKR run checkpointed at step 300 and continued on 2 ranks ends bitwise where the
    uninterrupted run does: the neck flags travel in the checkpoint's pair history, and the restart's
    first pair list (twice the skin) still reaches the necks."""
    import mpi_helper as mh
    from pardem.scene import read_state
    scene = str(_jkr_scene_file(tmp_path / "jkr.toml"))
    cli = [sys.executable, "-m", "pardem.cli", "run", scene, "--set", "output.checkpoint_interval=300"]

    def run(*args, ranks=1):
        cmd = (mh.mpirun_cmd(ranks) if ranks > 1 else []) + cli + list(args)
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=600, env=mh.mpi_env(), cwd=ROOT)
        assert r.returncode == 0, r.stderr
    run("--out", str(tmp_path / "A"), "--steps", "600")
    run("--out", str(tmp_path / "B"), "--steps", "450")
    run("--out", str(tmp_path / "C"), "--restart", str(tmp_path / "B" / "checkpoints" / "step0000000300"),
        "--steps", "600", ranks=2)
    a, b = read_state(str(tmp_path / "A")), read_state(str(tmp_path / "C"))
    assert len(a["contact_i"]) > 50 and (a["contact_history"][:, 3] == 1.0).all()     # every contact a neck
    for k in a:
        assert np.array_equal(a[k], b[k]), f"{k} differs"
