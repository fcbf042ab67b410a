"""Issue 19, laws that stay bounded: RNS-C's posture PD in its null-space term (spatial and planar), the task's
integral action with anti-windup (both spatial laws), and the deployable scenarios.

``tests/data/laws_before_issue19.json`` holds the laws' outputs at example inputs as computed by the code before
these terms existed (commit 66f2d55, hex floats): with the new gains 0 the outputs must equal them bit for bit.
"""
from __future__ import annotations

import json
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from rnsfmu.controller.laws import Controller
from rnsfmu.controller.spatial_task import NZ, SpatialTaskController
from rnsfmu.plant import ArmModel, panda, paper_arm

DATA = json.loads((Path(__file__).parent / "data" / "laws_before_issue19.json").read_text())


def _unhex(values):
    return np.array([float.fromhex(v) for v in values])


def _c(ctrl, values: dict):
    """The law's parameter vector: the recorded values by name, the parameters new since then at their defaults."""
    full = {p.name: float(p.value) for p in ctrl.params}
    full.update({k: v for k, v in values.items() if k in full})
    return np.array([full[n] for n in ctrl.names])


@pytest.fixture(scope="module")
def spatial_laws():
    return {kind: SpatialTaskController(panda(), kind) for kind in ("rns", "os")}


def _spatial_args(ctrl, case):
    args = {k: np.array(v) for k, v in DATA["spatial_inputs"].items()}
    args["c"] = _c(ctrl, case["c"])
    return args


def test_spatial_laws_with_new_terms_off_are_bit_identical(spatial_laws):
    """kp_posture = 0 (RNS-C's posture PD off) and ki = ki_rot = ki_f = 0: every output at every recorded
    input equals the pre-issue-19 law's bit for bit, with and without the integrator input (any z)."""
    z = np.array([1e-3, -2e-3, 5e-4, 3e-3, -1e-3, 2e-3, 0.4])     # inside the default limits
    for case in DATA["spatial"]:
        ctrl = spatial_laws[case["kind"]]
        args = _spatial_args(ctrl, case)
        for fn, extra in ((ctrl.function(), {}), (ctrl.function(integral=True), {"z": z})):
            got = fn.call({**args, **extra})
            for name, ref in case["outputs"].items():
                np.testing.assert_array_equal(np.array(got[name]).ravel(), _unhex(ref),
                                              err_msg=f"{case['kind']} {case['c']} output {name}")
            if extra:
                assert np.all(np.array(got["z_rate"]) == 0)      # gains 0: the integrators stay at rest


def test_planar_laws_with_posture_off_are_bit_identical():
    arm = ArmModel(paper_arm())
    inputs = {k: np.array(v) for k, v in DATA["planar_inputs"].items()}
    for case in DATA["planar"]:
        ctrl = Controller(arm, case["kind"])
        got = ctrl.function().call({**inputs, "c": _c(ctrl, case["c"]), "p": arm.layout.values})
        for name, ref in case["outputs"].items():
            np.testing.assert_array_equal(np.array(got[name]).ravel(), _unhex(ref),
                                          err_msg=f"{case['kind']} {case['c']} output {name}")


def _projector(M_Al, M_l, dyn: bool):
    """P_null = I - G M_Al for G = M_Al^+ or the dynamically consistent (24) M_l^-1 M_Al^T (M_Al M_l^-1 M_Al^T)^-1."""
    if dyn:
        Y = np.linalg.solve(M_l, M_Al.T)
        G = Y @ np.linalg.inv(M_Al @ Y)
    else:
        G = np.linalg.pinv(M_Al)
    return np.eye(M_Al.shape[1]) - G @ M_Al


@pytest.mark.parametrize("dyn", [0.0, 1.0])
def test_spatial_rns_posture_pd_acts_in_the_null_space_only(spatial_laws, dyn):
    """Closed loop on the exact model (forward dynamics under the measured contact wrench): the posture PD changes
    the joint acceleration by d with J6 d = 0 (the task untouched) and P_null d = P_null kp_posture (q_posture -
    theta) (P_null of the inverse chosen by dyn_consistent)."""
    ctrl = spatial_laws["rns"]
    arm = ctrl.arm
    case = next(c for c in DATA["spatial"] if c["kind"] == "rns")
    args = _spatial_args(ctrl, case)
    kp, q_post = 25.0, np.asarray(panda().q0, float)
    names = ctrl.names
    c = args["c"].copy()
    c[names.index("k_null")], c[names.index("dyn_consistent")] = 10.0, dyn
    c_on = c.copy()
    c_on[names.index("kp_posture")] = kp
    f = ctrl.function()
    tau0 = np.array(f.call({**args, "c": c})["tau"]).ravel()
    tau1 = np.array(f.call({**args, "c": c_on})["tau"]).ravel()
    th, thd, p = args["theta"], args["theta_dot"], args["p"]
    w = np.r_[0.0, 0.0, args["f_meas"], 0.0, 0.0, 0.0]          # normal +z: the table's wrench on the TCP
    fns = arm.functions()
    d = np.array(fns["fd"](th, thd, tau1, w, p)).ravel() - np.array(fns["fd"](th, thd, tau0, w, p)).ravel()
    J6 = np.array(fns["J6"](th, p))
    t = ctrl.law.rns.terms(th, thd, p)
    P = _projector(np.array(t["M_Al"]), np.array(t["M_l"]), dyn > 0.5)
    a_p = kp * (q_post - th)
    assert np.linalg.norm(d) > 1e-2                              # it acts ...
    assert np.linalg.norm(J6 @ d) < 1e-9 * np.linalg.norm(d)     # ... not on the task ...
    np.testing.assert_allclose(P @ d, P @ a_p, atol=1e-8 * np.linalg.norm(a_p))   # ... as the PD's stiffness


def test_planar_rns_posture_pd_acts_in_the_null_space_only():
    arm = ArmModel(paper_arm())
    ctrl = Controller(arm, "rns")
    inputs = {k: np.array(v) for k, v in DATA["planar_inputs"].items()}
    p = arm.layout.values
    c0 = ctrl.vector(k_null=2.0)
    c1 = ctrl.vector(k_null=2.0, kp_posture=25.0)
    f = ctrl.function()
    tau0, tau1 = (np.array(f.call({**inputs, "c": c, "p": p})["tau"]).ravel() for c in (c0, c1))
    th = inputs["theta"]
    M = np.array(arm.functions()["M"](th, p))
    d = np.linalg.solve(M, tau1 - tau0)                  # the same contact force in both: d = M^-1 (tau1 - tau0)
    J = np.array(arm.functions()["J6"](th, p))[list(arm.desc.plane), :]
    t = ctrl.rns.terms(th, inputs["theta_dot"], p)
    P = _projector(np.array(t["M_Al"]), np.array(t["M_l"]), False)
    a_p = 25.0 * (np.asarray(paper_arm().q0) - th)
    assert np.linalg.norm(d) > 1e-2
    assert np.linalg.norm(J @ d) < 1e-9 * np.linalg.norm(d)
    np.testing.assert_allclose(P @ d, P @ a_p, atol=1e-8 * np.linalg.norm(a_p))


def test_integrator_step_clamps_and_rate_stops_at_the_limits(spatial_laws):
    ctrl = spatial_laws["os"]
    names = ctrl.names
    cv = np.array([p.value for p in ctrl.params], dtype=float)
    cv[names.index("integral.position_max")], cv[names.index("integral.orientation_max")] = 0.02, 0.1
    cv[names.index("integral.force_max")] = 2.0
    zmax = np.array([0.02] * 3 + [0.1] * 3 + [2.0])
    step, rate = ctrl.integrator_step(), ctrl.integrator_rate()
    z = np.array([0.0, 0.019, -0.019, 0.05, 0.0995, -0.1, 1.0])
    r = np.array([1.0, 1.0, -1.0, 2.0, 1.0, 1.0, -3.0])
    got = np.array(step(z, r, 1e-3, cv)).ravel()
    np.testing.assert_array_equal(got, np.clip(z + 1e-3 * r, -zmax, zmax))      # explicit Euler, then the clamp
    zl = np.array([0.02, -0.02, 0.0, 0.1, -0.1, 0.0, 2.0])
    rl = np.array([1.0, 1.0, 1.0, -1.0, -1.0, 0.0, 1.0])
    np.testing.assert_array_equal(np.array(rate(zl, rl, cv)).ravel(), [0, 1, 1, -1, 0, 0, 0])   # outwards: held


def test_integral_enters_each_reference_with_its_gain(spatial_laws):
    """With only z_f != 0, OS-C's torque changes as a normal force ki_f z_f more (J^T [-ki_f z_f n; 0], n = +z);
    with only z_p, as a task acceleration ki P_t z_p more (J^T M_e [ki P_t z_p; 0]), P_t the plane's projector."""
    ctrl = spatial_laws["os"]
    case = next(c for c in DATA["spatial"] if c["kind"] == "os")
    args = _spatial_args(ctrl, case)
    names = ctrl.names
    args["c"][names.index("ki")], args["c"][names.index("ki_f")] = 300.0, 20.0
    f = ctrl.function(integral=True)
    tau = lambda z: np.array(f.call({**args, "z": z})["tau"]).ravel()          # noqa: E731
    arm = ctrl.arm
    th, p = args["theta"], args["p"]
    J = np.array(arm.functions()["J6"](th, p))
    M = np.array(arm.functions()["M"](th, p))
    M_e = np.linalg.inv(J @ np.linalg.solve(M, J.T))
    z0 = np.zeros(NZ)
    zf = z0.copy()
    zf[6] = 0.05
    np.testing.assert_allclose(tau(zf) - tau(z0), J.T @ np.r_[0, 0, -20.0 * 0.05, 0, 0, 0], atol=1e-9)
    zp = z0.copy()
    zp[0:3] = [1e-3, -2e-3, 4e-3]                    # the normal part (z) is projected out
    np.testing.assert_allclose(tau(zp) - tau(z0), J.T @ M_e @ np.r_[300 * 1e-3, 300 * -2e-3, 0, 0, 0, 0],
                               atol=1e-8)
    assert np.array(f.call({**args, "z": z0})["z_rate"]).ravel()[6] == pytest.approx(10.0 - 9.5)


def test_fci_gravity_command_omits_the_models_gravity(spatial_laws):
    """fci_gravity = 1: the command is the law's torque minus g(q) of the controller's model (1e-9), so the robot's
    own compensation (the plant's fci_gravity) restores it when the models agree."""
    for kind, ctrl in spatial_laws.items():
        case = next(c for c in DATA["spatial"] if c["kind"] == kind)
        args = _spatial_args(ctrl, case)
        f = ctrl.function()
        tau0 = np.array(f.call(args)["tau"]).ravel()
        args["c"][ctrl.names.index("fci_gravity")] = 1.0
        tau1 = np.array(f.call(args)["tau"]).ravel()
        g = np.array(ctrl.arm.functions()["g"](args["theta"], args["p"])).ravel()
        np.testing.assert_allclose(tau1, tau0 - g, rtol=0, atol=1e-9 * np.max(np.abs(tau0)))


def test_deploy_scenarios_carry_the_documented_gains():
    from rnsfmu.scenarios import load_scenario
    for name, kind in (("panda-os-deploy", "os"), ("panda-rns-deploy", "rns")):
        s = load_scenario(name)
        c = dict(zip(s.controller_names, s.c))
        assert s.controller == kind
        assert (c["kp"], c["kd"], c["kp_rot"], c["kd_rot"], c["kf"]) == (2500.0, 100.0, 2500.0, 100.0, 5.0)
        assert (c["ki"], c["ki_rot"], c["ki_f"]) == (25000.0, 25000.0, 100.0)
        assert (c["integral.position_max"], c["integral.orientation_max"], c["integral.force_max"]) == (0.001, 0.004, 0.4)
        assert (c["kp_posture"], c["k_null"], c["dyn_consistent"]) == (25.0, 10.0, 1.0 if kind == "rns" else 0.0)
        # the documented poles of s^3 + kd s^2 + kp s + ki: -69 and -15.5 +- 11j
        poles = np.roots([1, c["kd"], c["kp"], c["ki"]])
        np.testing.assert_allclose(sorted(poles.real), [-69.03, -15.48, -15.48], atol=0.01)
        np.testing.assert_allclose(sorted(np.abs(poles.imag)), [0.0, 11.06, 11.06], atol=0.01)
        fr3 = dict(zip(load_scenario(f"fr3-{kind}-deploy").controller_names, load_scenario(f"fr3-{kind}-deploy").c))
        assert all(fr3[k] == c[k] for k in ("kp", "kd", "ki", "ki_f", "kp_posture", "k_null", "dyn_consistent"))
        np.testing.assert_array_equal([c[f"q_posture[{k}]"] for k in range(1, 8)], s.theta0)


def _mass_error(factor=1.1) -> dict:
    """model.linkK.mass overrides: the seven link masses of the controller's model times ``factor``."""
    arm = ArmModel(panda())
    names = [p.name for p in arm.layout.parameters]
    return {f"model.link{k}.mass": factor * float(arm.layout.values[names.index(f"link{k}.mass")])
            for k in range(1, 8)}


@pytest.mark.slow
@pytest.mark.parametrize("law", ["panda-os-deploy", "panda-rns-deploy"])
def test_integral_removes_the_steady_error_of_a_wrong_model(law):
    """The controller's link masses 10 % too large, the TCP held on the table (the path starts after the run):
    without the integral (ki = ki_rot = ki_f = 0) the gravity-model error leaves a steady TCP, orientation and
    force error; with the deployable gains the integral removes them (reference engine: the CasADi functions)."""
    from rnsfmu.scenarios import load_scenario
    from rnsfmu.families.spatial.study import simulate
    hold = {"stop_time": 2.0, "t_start": 3.0, **_mass_error()}
    errors = {}
    for on in (False, True):
        off = {} if on else {"ki": 0.0, "ki_rot": 0.0, "ki_f": 0.0}
        tab = simulate(load_scenario(law, **hold, **off), progress=False)
        last = tab["t"] >= 1.8
        errors[on] = (np.max(tab["position_error"][last]), np.max(tab["orientation_error"][last]),
                      np.max(np.abs(tab["f_des"] - tab["f_normal"])[last]))
    (p0, o0, f0), (p1, o1, f1) = errors[False], errors[True]
    assert p0 > 1e-4 and o0 > 5e-4 and f0 > 0.3           # the model error's cost without the integral ...
    assert p1 < 0.01 * p0 and o1 < 0.01 * o0 and f1 < 0.01 * f0   # ... and what the integral leaves of it


@pytest.fixture(scope="module")
def panda_fmus():
    from rnsfmu.fmu.spatial_models import build_arm
    from rnsfmu.plant.arms import arm_description
    return build_arm(arm_description("panda"), Path(__file__).resolve().parents[1] / "build" / "fmus", name="panda")


@pytest.mark.slow
@pytest.mark.parametrize("law", ["panda-os-deploy", "panda-rns-deploy"])
def test_fmu_integrators_equal_the_reference(law, panda_fmus, tmp_path):
    """The controller FMU's integrators (its state, stepped in doStep) and the reference simulation's (carried beside
    the plant's state): with a wrong model, so that the integrals work, the fmpy run (Gauss-Seidel) equals the
    reference run to 1e-9 of each column's scale; the FMU's integral_* outputs are its state."""
    from rnsfmu import engines
    from rnsfmu.scenarios import load_scenario
    from rnsfmu.families.spatial.study import simulate
    s = load_scenario(law, stop_time=1.5, **_mass_error())
    ref = simulate(s, progress=False)
    fmu_dir = next(iter(panda_fmus.values())).parent
    got = engines.run_ssp(engines.pack(s, fmu_dir, tmp_path), "gauss-seidel")
    assert got.columns == ref.columns and got.data.shape == ref.data.shape
    scale = np.maximum(1.0, np.max(np.abs(ref.data), axis=0))
    err = np.max(np.abs(got.data - ref.data), axis=0) / scale
    assert err.max() < 1e-9, f"{ref.columns[int(np.argmax(err))]} differs by {err.max():.3g}"
    raw = got.raw
    zf = raw.data[:, raw.columns.index("controller.integral_force")]
    assert np.max(np.abs(zf)) > 1e-3                   # the integrator worked (the force error's integral)
