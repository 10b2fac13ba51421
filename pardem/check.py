"""``pardem check CONFIG``: what a run will cost and whether it is safe, before it starts (docs/physics.md §3).

Reports the critical time step T_c = √(m_min/k_max) (and the Rayleigh time
for Hertz contacts), the chosen Δt as a fraction of T_c with the guidance
below, the particle count, for protocol presets the inertial number
I = γ̇ d / √(P/ρ) each loading stage will reach, and the expected wall time on
this machine from a short timed run of the actual scene.

The guidance (Δt against T_c, the quasi-static limit of I) is :mod:`pardem.stability`'s.

Inertial numbers are estimated the way the uniaxial protocol measures them for its warning: the
largest I = γ̇ d / √(P/ρ) of a stage over the rows whose stress exceeds 5 % of the stage's peak,
with γ̇ = v/H and H the sample height (solid volume over the cross-section and an assumed
porosity). Quasi-static needs I < 1e-3.
"""
from __future__ import annotations

import time

from pardem.config import validate
from pardem.protocols.silo import expand as expand_silo
from pardem.protocols.uniaxial import expand as expand_uniaxial
from pardem.scene import Scene
from pardem.stability import INERTIAL_LIMIT, STRESS_FLOOR, dt_verdict, inertial_number

# assumed before a run to turn speeds into strain rates and to guess the unconfined peak; measured on
# tests/data/uniaxial_tiny.toml at 8 kPa: porosity 0.60 at the platen's first contact (H = 11.3 mm),
# 0.53 after unloading (H = 9.5 mm), σ_u/σ1 = 0.24; limestone 16 and 36 kPa: σ_u/σ1 = 0.14, 0.09
POROSITY_CONFINED = 0.6
POROSITY_UNCONFINED = 0.5
SIGMA_U_RATIO = 0.2


def check(raw: dict, timing_steps: int = 300) -> dict:
    """Estimate T_c, Δt/T_c, counts, inertial numbers and wall time of a configuration (serial)."""
    protocol = None
    if "uniaxial" in raw:
        cfg, proto = expand_uniaxial(raw)
        protocol = "uniaxial"
    elif "silo" in raw:
        cfg, proto = expand_silo(raw)
        protocol = "silo"
    else:
        cfg, proto = validate(raw), None
    scene = Scene(cfg)
    sim = scene.sim
    scene.insert_due()
    s = cfg["simulation"]
    dt, frac = sim.set_time_step(dt=s.get("dt"), fraction=s.get("dt_fraction"))
    t_c = sim.critical_time_step()
    n = sim.n_bodies + sum(p["remaining"] for p in scene.pending)
    report = {"protocol": protocol, "bodies": int(n), "spheres": int(sim.elem_pos.shape[0]), "critical_time_step_s": t_c,
              "dt_s": dt, "dt_fraction_of_tc": frac, "dt_verdict": dt_verdict(frac), "stages": []}
    if protocol == "uniaxial":
        d = proto["particle_diameter"]
        rho = cfg["materials"][cfg["species"][proto["species"]]["material"]]["density"]
        solid_height = float(sim.body_volume[: sim.n_bodies].mean()) * n / proto["area"]
        h_c, h_u = solid_height / (1 - POROSITY_CONFINED), solid_height / (1 - POROSITY_UNCONFINED)
        sigma1 = min(proto["levels_kPa"]) * 1e3
        for name, speed, h, peak in (("confined", proto["confined_speed"], h_c, sigma1),
                                     ("unconfined", proto["unconfined_speed"], h_u, SIGMA_U_RATIO * sigma1)):
            i = inertial_number(speed, h, d, STRESS_FLOOR * peak, rho)
            report["stages"].append({"stage": name, "strain_rate_1_s": speed / h, "sample_height_m": h,
                                     "inertial_number": i, "inertial_number_at_peak": inertial_number(
                                         speed, h, d, peak, rho), "quasi_static": i < INERTIAL_LIMIT})
        steps = (proto["settle_max_time"] + 0.25 * h_c / proto["confined_speed"]
                 + len(proto["levels_kPa"]) * (proto["relax_time"] + 0.05 * h_c / proto["confined_speed"]
                                               + proto["unconfined_max_strain"] * h_u / proto["unconfined_speed"])) / dt
    elif protocol == "silo":
        steps = (proto["settle_max_time"] + proto["discharge_time"]) / dt
    else:
        run = cfg["run"]
        steps = run.get("steps") or (run.get("until", 0.0) / dt)
    sim.run(steps=20)                                 # compile / load the kernels
    t0 = time.perf_counter()
    sim.run(steps=timing_steps)
    rate = timing_steps / (time.perf_counter() - t0)
    report.update(estimated_steps=int(steps), measured_steps_per_s=rate,
                  estimated_wall_time_s=steps / rate * (n / max(sim.n_bodies, 1)))
    return report


def format_report(r: dict) -> str:
    lines = [f"bodies: {r['bodies']}" + (f"  (protocol: {r['protocol']})" if r["protocol"] else ""),
             f"critical time step T_c = {r['critical_time_step_s']:.4g} s",
             f"time step dt = {r['dt_s']:.4g} s = {r['dt_fraction_of_tc']:.3f} T_c: {r['dt_verdict']}"]
    for st in r["stages"]:
        lines.append(f"stage {st['stage']}: strain rate {st['strain_rate_1_s']:.3g} 1/s, largest inertial number "
                     f"{st['inertial_number']:.2e} (at {STRESS_FLOOR:.0%} of the stage's peak stress; "
                     f"{st['inertial_number_at_peak']:.2e} at the peak): "
                     f"{'quasi-static' if st['quasi_static'] else f'NOT quasi-static (> {INERTIAL_LIMIT:g}): lower the platen speed'}")
    lines.append(f"estimated steps: {r['estimated_steps']:,}; measured {r['measured_steps_per_s']:,.0f} steps/s "
                 f"on this machine (1 rank, current scene) -> about {r['estimated_wall_time_s'] / 60:.1f} min")
    return "\n".join(lines)
