"""Linear analysis of the sampled loop (issue 7): Jacobians, modes, stability limits, the analyze report."""
import argparse
import math

import numpy as np
import pytest

from rnsfmu import analysis as an
from rnsfmu import analysis_fmu as af
from rnsfmu.families.planar import study as refsim
from rnsfmu.sampling import UnstableRun
from rnsfmu.scenarios import ScenarioError, load_scenario

K_SAMPLE = 1500          # t = 1.5 s: moving, pressing with 10 N


def _colwise_rel(a, b):
    """Per column: max |a - b| / max |b| (scale-aware for columns of very different units)."""
    scale = np.maximum(np.abs(b).max(axis=0), 1e-300)
    return float((np.abs(a - b).max(axis=0) / scale).max())


@pytest.fixture(scope="module")
def paths():
    """Nominal paths (loop states, references) of the cases used below."""
    out = {}
    for name, delay, ov in (("study1-os", False, {}), ("study1-rns", False, {}), ("study1-rns", True, {}),
                            ("study1-rns", False, {"fb_mode": 1})):
        s = load_scenario(name, **ov)
        _, Z, R = an.nominal_path(s, delay)
        out[(name, delay, bool(ov))] = (s, Z, R)
    return out


# ------------------------------------------------------------------ the CasADi linearisation

@pytest.mark.parametrize("case", [("study1-os", False, False), ("study1-rns", False, False),
                                  ("study1-rns", True, False)])
def test_casadi_jacobian_equals_central_differences_of_refsim(paths, case):
    """A = dz_{k+1}/dz_k (exact AD) equals central differences of refsim's own sample step to 1e-6 (per column).

    (The references enter refsim through t and w, not as r; B is checked against the FMU/CasADi parts below.)
    """
    s, Z, R = paths[case]
    delay = case[1]
    fn = refsim.sample_function(s.controller, s.n_substeps, s.n_waypoints, s.arm)
    q, c, w, h = np.asarray(s.q), np.asarray(s.c), np.asarray(s.w), s.substep
    for k in (0, K_SAMPLE):
        t = k * s.sampling_period

        def F(z):
            if delay:
                _, xn, _, tc = fn(z[:6], z[6:], z[6:], 1.0, t, q, c, w, h)
                return np.concatenate([np.array(xn).ravel(), np.array(tc).ravel()])
            _, xn, _, _ = fn(z, np.zeros(3), np.zeros(3), 0.0, t, q, c, w, h)
            return np.array(xn).ravel()

        lin = an.linearize(s, Z[k], R[k], t, delay=delay)
        np.testing.assert_allclose(lin.z_next, F(Z[k]), rtol=0, atol=1e-12)
        cols = []
        for i in range(Z.shape[1]):
            e = np.zeros(Z.shape[1])
            e[i] = 1e-6 if i < 6 else 1e-3
            cols.append((F(Z[k] + e) - F(Z[k] - e)) / (2 * e[i]))
        assert _colwise_rel(np.column_stack(cols), lin.A) < 1e-6


def test_step_map_reproduces_the_reference_path(paths):
    s, Z, R = paths[("study1-rns", True, False)]
    fn = an.step_map("rns", s.n_substeps, True, False)
    for k in (0, 1, 2999, 5999):
        z_next = np.array(fn(Z[k], R[k], np.asarray(s.q), np.asarray(s.c), s.substep)[0]).ravel()
        np.testing.assert_allclose(z_next, Z[k + 1], rtol=1e-12, atol=1e-12)


# ------------------------------------------------------------------ the FMU route

@pytest.mark.parametrize("case", [("study1-os", False, False), ("study1-rns", True, False),
                                  ("study1-rns", False, True)])
def test_fmu_assembled_jacobian(fmus, paths, case):
    """FMU exact parts == CasADi to 1e-9 (measured <= 1e-12); differenced plant step to 1e-8 (measured <= 2e-9).

    Exact (fmi2GetDirectionalDerivative): the controller's d tau / d inputs (Step Mode) and the plant's
    d f_normal / d x (Initialization Mode, w.r.t. theta0 / theta_dot0). Differenced: the plant's step over one
    communication interval w.r.t. the state (restart with perturbed theta0 / theta_dot0) and the held torque,
    central differences with Richardson extrapolation: truncation O(h^4) is negligible, the rounding of the
    outputs (~1e-16 |y|) divided by the step (1e-4 rad or rad/s, 0.1 N m) leaves 1e-11 .. 2e-9 per column
    (the worst: the base force after the step, |y| ~ 1e4 N, in the small theta_dot columns), so 1e-8 has
    margin while 1e-9 per entry cannot be promised for a differenced quantity.
    """
    s, Z, R = paths[case]
    delay = case[1]
    k = K_SAMPLE
    P = af.fmu_parts(s, Z[k], R[k], fmus, delay)
    Cp = af.casadi_parts(s, Z[k], R[k], delay)
    for key in ("C_theta", "C_theta_dot", "C_f", "C_r", "meas_x"):
        assert _colwise_rel(P[key], Cp[key]) < 1e-9, key
    if case[2]:
        assert _colwise_rel(P["C_bf"], Cp["C_bf"]) < 1e-9
    np.testing.assert_array_equal(P["tau_cmd"], Cp["tau_cmd"])
    for key in ("Phi_x", "Phi_u", "Psi_x", "Psi_u"):
        assert _colwise_rel(P[key], Cp[key]) < 1e-8, key
    lin = an.linearize(s, Z[k], R[k], k * s.sampling_period, delay=delay)
    A_c, B_c = af.assemble(Cp)
    assert _colwise_rel(A_c, lin.A) < 1e-10 and _colwise_rel(B_c, lin.B) < 1e-10     # the assembly itself
    mixed = dict(P, **{key: Cp[key] for key in ("Phi_x", "Phi_u", "Psi_x", "Psi_u")})
    A_m, B_m = af.assemble(mixed)                      # only the exact FMU parts
    assert _colwise_rel(A_m, lin.A) < 1e-9 and _colwise_rel(B_m, lin.B) < 1e-9
    A_f, B_f = af.assemble(P)                          # everything from the FMUs
    assert _colwise_rel(A_f, lin.A) < 1e-8 and _colwise_rel(B_f, lin.B) < 1e-8


# ------------------------------------------------------------------ modes at rest

@pytest.mark.parametrize("name", ["study1-os", "study1-rns"])
def test_task_modes_at_the_start_of_study1(name):
    s = load_scenario(name)
    lin = an.linearize_rest(s)
    modes = lin.modes()
    tan = an.mode_of(modes, "tangent")
    assert tan.omega_n == pytest.approx(10.0, rel=0.02) and tan.zeta == pytest.approx(0.5, rel=0.02)
    exp = an.expected_rest_modes(s)
    # the exact ZOH prediction of the double integrator (RK4 is exact for a constant acceleration)
    assert min(abs(tan.eigenvalue - e) for e in exp["tangent"]) < 1e-9
    # the force loop: 1-DOF contact with the EE mobility along the normal, ZOH of f_ref
    nor = an.mode_of(modes, "normal")
    tol = 1e-9 if name == "study1-os" else 1e-4     # RNS-C's normal response differs by ~5e-6 (finite m0)
    assert min(abs(nor.eigenvalue - e) for e in exp["normal"]) < tol
    # python-control agrees on the continuous equivalents
    wn, zeta, poles = lin.ss().damp()
    i = int(np.argmin(np.abs(poles - tan.eigenvalue)))
    assert wn[i] == pytest.approx(tan.omega_n, rel=1e-9) and zeta[i] == pytest.approx(tan.zeta, rel=1e-9)


@pytest.mark.parametrize("name", ["study1-os", "study1-rns"])
def test_self_motion_at_rest_is_a_jordan_block_at_one(name):
    """No null-space term: eigenvalue 1 of algebraic multiplicity 2 but geometric multiplicity 1.

    One self-motion DOF gives a free position and a free velocity: S^T A S = [[1, T], [0, 1]]. A perturbed
    Jordan block splits by ~sqrt(eps), so each eigenvalue is only within ~1e-8 of 1; their mean is exact.
    """
    s = load_scenario(name)
    lin = an.linearize_rest(s)
    free = an.marginal_modes(lin.modes())
    assert len(free) == 2
    assert all(abs(m.eigenvalue - 1) < 1e-6 for m in free)
    assert abs(np.mean([m.eigenvalue for m in free]) - 1) < 1e-12
    T = s.sampling_period
    np.testing.assert_allclose(an.self_motion_block(lin), [[1, T], [0, 1]], atol=1e-12)
    sv = np.linalg.svd(lin.A - np.eye(lin.A.shape[0]), compute_uv=False)
    assert sv[-1] < 1e-12 and sv[-2] > 1e-5          # one eigenvector only: defective, not a double pair
    # and the loop is stable once these are set aside
    ok, rho, nfree = an.is_stable(lin)
    assert ok and rho < 1 and nfree == 2


@pytest.mark.parametrize("name", ["study2-os", "study2-rns"])
def test_null_space_damping_at_rest(name):
    s = load_scenario(name)
    T, K = s.sampling_period, s.value("controller.k_null")
    lin = an.linearize_rest(s)
    null = sorted((m for m in lin.modes() if m.label == "null"), key=lambda m: m.modulus)
    assert len(null) == 2
    assert null[0].modulus == pytest.approx(math.exp(-K * T), rel=0.01)
    assert null[0].modulus == pytest.approx(1 - K * T, abs=1e-9)   # the exact ZOH value
    assert abs(null[1].eigenvalue - 1) < 1e-9                     # the self-motion position stays free


# ------------------------------------------------------------------ stability limits

@pytest.mark.parametrize("name", ["study1-os", "study1-rns"])
def test_stiffness_limit_checked_by_simulation(name):
    """10 % inside the predicted K_max (T = 1 ms, no delay) the 6 s run is stable, 10 % outside it diverges."""
    s = load_scenario(name)
    L = an.stability_limit(s, "stiffness", delay=False)
    assert L.status == "limit" and 1e5 < L.value < 1e7
    assert L.bracket[1] / L.bracket[0] - 1 <= an.RESOLUTION
    refsim.simulate(load_scenario(name, **{"surface.stiffness": 0.9 * L.value}), progress=False)
    with pytest.raises(UnstableRun):
        refsim.simulate(load_scenario(name, **{"surface.stiffness": 1.1 * L.value}), progress=False)


def test_limits_with_delay_are_lower_and_period_limit_brackets():
    s = load_scenario("study1-os")
    K0, K1 = (an.stability_limit(s, "stiffness", delay=d).value for d in (False, True))
    T0, T1 = (an.stability_limit(s, "period", delay=d).value for d in (False, True))
    assert K1 < K0 and T1 < T0
    assert an.stable_at(s, period=T0, delay=False)[0] and not an.stable_at(s, period=T0 * 1.01, delay=False)[0]


# ------------------------------------------------------------------ errors

def test_errors_are_explicit():
    with pytest.raises(ScenarioError, match="unknown scenario"):
        an.analyze("no-such-scenario", None, plots=False, quiet=True)
    s = load_scenario("study1-os")
    with pytest.raises(an.AnalysisError, match="outside the map's range"):
        an.stable_at(s, stiffness=1e8)
    with pytest.raises(an.AnalysisError, match="outside the map's range"):
        an.stable_at(s, period=20e-3)
    with pytest.raises(an.AnalysisError, match="outside the map's range"):
        an.stability_limit(s, "stiffness", range=(1e2, 1e6))
    # a singular point: the arm stretched out (J of rank 1, the mobility tensor singular)
    with pytest.raises(an.AnalysisError, match="singular"):
        an.linearize(s, np.zeros(6), np.zeros(4))
    # over a range where no point is stable: marked, no number
    L = an.stability_limit(s, "stiffness", range=(1e3, 1e4), period=10e-3)
    assert L.status == "unstable over the range" and math.isnan(L.value) and L.text().startswith("<")


def test_path_gap_is_marked_not_filled():
    s = load_scenario("study1-os", stop_time=0.01)
    path = an.linearize_path(s)
    assert not path.gaps and np.all(np.isfinite(path.A))
    path.A[3] = np.nan
    path.gaps.append((3, "non-finite A (singular linearisation)"))
    with pytest.raises(an.AnalysisError, match="no linearisation"):
        path.at(3)
    with pytest.raises(an.AnalysisError, match="singular samples"):
        an.null_space_transfer(path)
    pp = an.path_poles(path)
    assert np.all(np.isnan(pp["poles"][3])) and np.all(np.isfinite(pp["poles"][4]))


# ------------------------------------------------------------------ the report

def test_analyze_short_run_and_cli_hook(tmp_path, capsys):
    res = an.analyze("study1-rns", tmp_path, maps=False, stop_time=0.5)
    out = capsys.readouterr().out
    assert "tangent lambda" in out and "K_max" in out
    assert max(len(line) for line in out.splitlines()) <= 100, "the analysis text fits 100 columns"
    assert res["modes"]["start"]["tangent"]["omega_n"] == pytest.approx(10, rel=0.02)
    assert res["limits"][False]["stiffness"].status == "limit"
    for p in res["plots"]:
        assert (tmp_path / p.split("/")[-1]).stat().st_size > 1000
    parser = argparse.ArgumentParser()
    an.add_analyze_arguments(parser)
    args = parser.parse_args(["study1-os", "--out", str(tmp_path), "--no-maps", "--no-plots",
                              "--set", "stop_time=0.2"])
    assert an.cmd_analyze(args) == 0
