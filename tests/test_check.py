"""pardem check: the Δt verdict thresholds and the inertial-number formula (experiments/stability/README.md)."""
import math

from pardem.stability import DT_SAFE, DT_WARN, dt_verdict, inertial_number


def test_dt_verdict_follows_the_measured_thresholds():
    # time-step sweep: ≤ 0.3 T_c unchanged, 0.4 within the scatter, 0.5 T_c collapses undetected
    assert (DT_SAFE, DT_WARN) == (0.3, 0.4)
    assert dt_verdict(0.1) == "ok" and dt_verdict(0.3) == "ok"
    assert dt_verdict(0.35).startswith("risky")
    assert dt_verdict(0.5).startswith("too large") and dt_verdict(0.9).startswith("too large")


def test_inertial_number_is_strain_rate_times_d_over_sqrt_p_over_rho():
    # I = (v/H) d / sqrt(P/rho): 5 mm/s over 10 mm, d = 1 mm, 400 Pa, 1e4 kg/m^3 -> 5e-4 / 0.2
    assert math.isclose(inertial_number(0.005, 0.010, 1e-3, 400.0, 1e4), 2.5e-3, rel_tol=1e-12)
