"""Cost of a triangle-mesh wall against the analytic plane it triangulates (issue 26).

Scene: a bed of spheres (d = 1 mm, linear spring–dashpot with friction, g = 9.81) resting on a
floor, periodic in x and y. The floor is either the analytic plane z = 0 or a mesh of the same
plane with about 10 000 triangles (an n × n grid of squares, two triangles each). Both scenes run
the same steps from the same state; chunks of steps alternate between the two (the machine's
drift hits both alike), and the table gives the median step time of each, their ratio, the wall
contacts, the sphere–mesh candidates and the candidate triangles per candidate sphere.

    PYTHONPATH=. python benchmarks/bench_mesh_wall.py [--spheres 2000] [--triangles 10000]
                                                      [--steps 200] [--repeat 7]

Writes benchmarks/results/mesh_wall.json.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import tempfile
import time

import numpy as np

from pardem.contact.models import linear_row
from pardem.engine import Simulation
from pardem.particles.shapes import sphere_template
from pardem.walls.mesh import load_mesh
from pardem.walls.walls import Wall

D = 1e-3


def floor_stl(path: str, half: float, n: int) -> str:
    """STL of the square [-half, half]² at z = 0 cut into n × n squares (2 n² triangles)."""
    from stl import mesh as stl_mesh
    xs = np.linspace(-half, half, n + 1)
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    i, j = i.ravel(), j.ravel()
    a = np.stack([xs[i], xs[j], 0 * xs[i]], axis=1)
    b = np.stack([xs[i + 1], xs[j], 0 * xs[i]], axis=1)
    c = np.stack([xs[i + 1], xs[j + 1], 0 * xs[i]], axis=1)
    d = np.stack([xs[i], xs[j + 1], 0 * xs[i]], axis=1)
    tri = np.concatenate([np.stack([a, b, c], axis=1), np.stack([a, c, d], axis=1)])
    m = stl_mesh.Mesh(np.zeros(len(tri), dtype=stl_mesh.Mesh.dtype))
    m.vectors[:] = tri
    m.save(path)
    return path


def scene(floor: str, n_spheres: int, stl: str | None) -> Simulation:
    """Spheres in a square lattice, layers 1 d apart, the lowest resting on the floor."""
    per_layer = int(math.ceil(math.sqrt(n_spheres / 4))) ** 2
    side = int(math.sqrt(per_layer))
    half = 0.5 * side * 1.05 * D
    sim = Simulation([-half, -half, -D], [half, half, 6 * D], periodic=(True, True, False),
                     gravity=(0, 0, -9.81), seed=1)
    sim.add_material("p", 2500.0)
    sim.add_material("w", 7800.0)
    row = linear_row(3000.0, 3000.0 * 2 / 7, 0.3, mu=0.3, gamma_n=50.0, gamma_t=20.0)
    sim.set_contact("p", "p", row)
    sim.set_contact("p", "w", row)
    if floor == "plane":
        sim.add_wall(Wall("floor", "plane", "w", point=(0, 0, 0), normal=(0, 0, 1)))
    else:
        sim.add_wall(Wall("floor", "mesh", "w", mesh=load_mesh(stl)))
    xs = -half + (np.arange(side) + 0.5) * 1.05 * D
    x, y = np.meshgrid(xs, xs, indexing="ij")
    layers = int(math.ceil(n_spheres / per_layer))
    pos = np.concatenate([np.stack([x.ravel(), y.ravel(), np.full(per_layer, 0.499 * D + k * 1.0 * D)], axis=1)
                          for k in range(layers)])[:n_spheres]
    sim.add_bodies(sphere_template(0.5 * D), "p", pos)
    sim.set_time_step(fraction=0.2)
    sim.step(10)                      # warm-up: compilation / cache loading, first lists
    return sim, half


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--spheres", type=int, default=2000)
    ap.add_argument("--triangles", type=int, default=10000)
    ap.add_argument("--steps", type=int, default=200, help="steps per timed chunk")
    ap.add_argument("--repeat", type=int, default=7, help="chunks per scene (interleaved)")
    args = ap.parse_args()
    plane, half = scene("plane", args.spheres, None)
    n = int(round(math.sqrt(args.triangles / 2)))
    with tempfile.TemporaryDirectory() as tmp:
        stl = floor_stl(os.path.join(tmp, "floor.stl"), half, n)
        mesh, _ = scene("mesh", args.spheres, stl)
    times = {"plane": [], "mesh": []}
    for _ in range(args.repeat):
        for name, sim in (("plane", plane), ("mesh", mesh)):
            t0 = time.perf_counter()
            sim.step(args.steps)
            times[name].append((time.perf_counter() - t0) / args.steps)
    cand = mesh._mesh_lists[0]
    n_cand = int(cand[3])
    tri_per = float(cand[1][n_cand]) / max(n_cand, 1)
    t0 = time.perf_counter()
    for _ in range(5):
        mesh._build_wall_list()
    build = (time.perf_counter() - t0) / 5
    med = {k: statistics.median(v) for k, v in times.items()}
    result = {"spheres": args.spheres, "triangles": mesh.walls[0].mesh.n_triangles,
              "steps_per_chunk": args.steps, "repeat": args.repeat,
              "step_ms": {k: 1e3 * v for k, v in med.items()}, "ratio_mesh_over_plane": med["mesh"] / med["plane"],
              "wall_contacts": {"plane": int(plane.wall_contacts[0]), "mesh": int(mesh.wall_contacts[0])},
              "mesh_candidates": n_cand, "candidate_triangles_per_sphere": tri_per,
              "mesh_list_build_ms": 1e3 * build, "rebuilds": {"plane": plane.rebuilds, "mesh": mesh.rebuilds},
              "base_force_N": {"plane": float(-plane.wall_force[0, 2]), "mesh": float(-mesh.wall_force[0, 2])}}
    print(json.dumps(result, indent=1))
    out = os.path.join(os.path.dirname(os.path.abspath(__file__)), "results", "mesh_wall.json")
    os.makedirs(os.path.dirname(out), exist_ok=True)
    with open(out, "w") as fh:
        json.dump(result, fh, indent=1)


if __name__ == "__main__":
    main()
