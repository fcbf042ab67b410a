"""The two studies of the paper (Sec. 5.3) on the defaults: the expected orderings (design page Sec. 6).

Each scenario runs once per session (the ``runs`` fixture caches; a run costs ~2 s).
"""
import functools

import numpy as np
import pytest

from rnsfmu.families.planar.study import compute_metrics
from rnsfmu.sampling import UnstableRun
from rnsfmu.families.planar.study import simulate
from rnsfmu.scenarios import load_scenario

STUDY1 = ["study1-os", "study1-rns", "study1-rns21", "study1-os-90", "study1-rns-90", "study1-rns21-90"]


@functools.lru_cache(maxsize=None)
def _run(name, *items):
    s = load_scenario(name, **dict(items))
    table = simulate(s, progress=False)
    return s, table, compute_metrics(table, kind=s.controller, half_cycle_time=s.half_cycle_time)


@pytest.fixture(scope="session")
def runs():
    def get(name, **overrides):
        return _run(name, *sorted(overrides.items()))
    return get


@pytest.mark.parametrize("name", STUDY1)
def test_force_and_tangential_tracking(runs, name):
    """f reaches f_des = 10 N within 0.01 N after the 1 s ramp; the tangential error stays below 0.1 mm."""
    s, table, m = runs(name)
    after = table["t"] >= 1.0
    assert np.max(np.abs(table["f_normal"][after] - 10.0)) < 0.01
    assert m["max_force_error_after_1s"] < 0.01
    assert m["max_tangential_error"] < 1e-4


@pytest.mark.parametrize("suffix", ["", "-90"])
def test_os_has_larger_joint_velocity_peak_and_residual(runs, suffix):
    os_m, rns_m = runs("study1-os" + suffix)[2], runs("study1-rns" + suffix)[2]
    assert os_m["peak_qd_norm"] > rns_m["peak_qd_norm"]
    assert os_m["residual_qd_norm"] > rns_m["residual_qd_norm"]


def test_os_mobility_tensor_worse_conditioned_45(runs):
    """Design page Sec. 6 / paper Fig. 6: max cond(J M^-1 J^T) is higher under OS-C. Holds for the 0-45-0 arc
    (measured 7.66 vs 5.87) but NOT for the 0-90-0 variant (measured 8.38 vs 9.41: RNS-C's joint path reaches
    a more extended, worse-conditioned configuration near the half cycle), so only the 45 deg case is asserted."""
    os_m, rns_m = runs("study1-os")[2], runs("study1-rns")[2]
    assert os_m["max_cond_mobility"] > rns_m["max_cond_mobility"]


@pytest.mark.parametrize("suffix", ["", "-90"])
def test_reactionless_term_21_removes_the_residual(runs, suffix):
    rns, rns21 = runs("study1-rns" + suffix)[2], runs("study1-rns21" + suffix)[2]
    assert rns21["residual_qd_norm"] * 100 <= rns["residual_qd_norm"]


@pytest.mark.parametrize("suffix", ["", "-90"])
def test_rns_kinetic_energy_vanishes_at_the_half_cycle(runs, suffix):
    os_m, rns_m = runs("study1-os" + suffix)[2], runs("study1-rns" + suffix)[2]
    assert rns_m["kinetic_energy_half_cycle"] * 100 <= os_m["kinetic_energy_half_cycle"]


@pytest.mark.parametrize("name", ["study2-rns", "study2-os"])
def test_study2_nullspace_velocity_decays_at_rate_K(runs, name):
    """RNS-C: |(I - M_Al^+ M_Al) qd| decays at K = k_null within 1 %. OS-C: its null-space velocity in the
    kinetic-energy metric |(I - J_M# J) qd|_M does (the Euclidean norm does not: see metrics.NULLSPACE_NOTE).
    The EE stays at its start point (< 0.1 mm)."""
    s, table, m = runs(name)
    K = s.value("k_null")
    assert K == 1.0
    assert m["nullspace_decay_rate"] == pytest.approx(K, rel=0.01)
    assert m["nullspace_qd_0"] == pytest.approx(np.linalg.norm(s.theta_dot0), rel=1e-6)
    assert m["nullspace_qd_end"] < 0.02 * m["nullspace_qd_0"]
    assert m["max_ee_error"] < 1e-4 and m["final_ee_error"] < 1e-6


def test_fb_modes_agree(runs):
    """Consistent (0), delayed (1, the measured base force under the previous torque) and zero (2) F_B give the
    same peak joint-velocity norm within 1 % on study1-rns (m0 = 1e4 makes F_B's effect on the arm small)."""
    peaks = [runs("study1-rns", fb_mode=float(mode))[2]["peak_qd_norm"] for mode in (0, 1, 2)]
    assert max(peaks) - min(peaks) < 0.01 * peaks[0]


def test_one_sample_delay_changes_little(runs):
    """The Jacobi (one-sample delay) run stays within 1 % of Gauss-Seidel on the peak and keeps tracking."""
    gs, jac = runs("study1-rns")[2], runs("study1-rns", delay=True)[2]
    assert jac["peak_qd_norm"] == pytest.approx(gs["peak_qd_norm"], rel=0.01)
    assert jac["max_tangential_error"] < 1e-4 and jac["max_force_error_after_1s"] < 0.01


def test_printed_33_diverges():
    """The printed (33) writes M_Al^T S_v alpha_v where (11) needs M_Al^T (S_v alpha_v + S_dot_v v): it drops
    M_Al^T S_dot_v v, the centripetal term. With the heavy base M_Al ~ -m0 J (m0 = 1e4 kg), so the dropped
    torque is ~m0 J^T u v^2 / r: the closed loop no longer matches (10)-(11) and the run goes unstable before
    the end (measured: |tau| > 1e7 N m at t = 3.864 s)."""
    s = load_scenario("study1-rns", printed_33=1.0)
    with pytest.raises(UnstableRun) as info:
        simulate(s, progress=False)
    exc = info.value
    assert 0.0 < exc.time < s.stop_time
    assert exc.table is not None and len(exc.table) == round(exc.time / s.sampling_period) + 1
