"""Which wall, and where, when a run stops on the wall-overlap check (diagnostic for issue 10).

    python experiments/silo/diagnose_wall_overlap.py run PRESET --out DIR [--set ...]

Runs ``pardem`` (same arguments as the command line) with a hook on the engine's overlap stop: before it
raises, every owned sphere whose overlap with an active wall is at least min(r/2, the ratio that stopped
the run) times its radius r is printed with the wall's index and name, the overlap / radius, its distance
from the wall's reference point in the wall's plane (rho, m), its height above the wall point (m) and its
body's velocity (m/s). One rank.
"""
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))))
import pardem.engine as E  # noqa: E402
from pardem.walls.geometry import wall_overlap  # noqa: E402

_raise = E.Simulation._raise_overlap


def _report_then_raise(self, worst_ratio):
    for w, wl in enumerate(self.walls):
        if not self.wall_active[w]:
            continue
        g, s = self.wall_geom[w], self.wall_shift[w]
        for i in range(self.n_elem_owned):
            p, r = self.elem_pos[i], self.elem_radius[i]
            d = wall_overlap(self.wall_type[w], g, s[0], s[1], s[2], p[0], p[1], p[2], r)[0]
            if d >= min(0.5, worst_ratio) * r:
                rho = float(np.hypot(p[0] - g[0] - s[0], p[1] - g[1] - s[1]))
                print(f"DIAG wall {w} {getattr(wl, 'name', '?')}: element {i} overlap/r {d / r:.3f} rho {rho:.5f} m "
                      f"height {p[2] - g[2] - s[2]:+.5f} m body velocity {self.body_vel[self.elem_body[i]]}", flush=True)
    _raise(self, worst_ratio)


E.Simulation._raise_overlap = _report_then_raise

if __name__ == "__main__":
    from pardem.cli import main
    sys.exit(main(sys.argv[1:]))
