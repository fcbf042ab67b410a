"""The spatial path (issue 10): Panda FMUs against their CasADi functions and Pinocchio, the closed-loop task
identity, the path generator, and the engines against the spatial reference simulation.

The Panda FMUs are built once per session into build/fmus (content-hash cached, like the planar ones).
"""
from __future__ import annotations

import math
import shutil
from pathlib import Path

import numpy as np
import pytest

from helpers import rel
from rnsfmu import engines
from rnsfmu.families.spatial import study as spatial_study
from rnsfmu.controller.path import build_path, path_parameters
from rnsfmu.controller.spatial_task import SpatialTaskController, matrix_to_rpy
from rnsfmu.plant import ArmModel
from rnsfmu.plant.arms import arm_description
from rnsfmu.plant.description import panda_urdf_path, rpy_to_matrix
from rnsfmu.plant.table import TablePlant
from rnsfmu.scenarios import load_scenario, scenario_names

ROOT = Path(__file__).resolve().parents[1]
FMU_DIR = ROOT / "build" / "fmus"
TOL_FMU = 1e-12
TOL_ENGINE = 1e-9


@pytest.fixture(scope="session")
def panda_fmus():
    from rnsfmu.fmu.spatial_models import build_arm
    return build_arm(arm_description("panda"), FMU_DIR, name="panda")


class Slave:
    """An FMU instance through fmpy's FMU2Slave, addressed by variable name."""

    def __init__(self, fmu: Path, tmp: Path):
        from fmpy import extract, read_model_description
        from fmpy.fmi2 import FMU2Slave
        self.md = read_model_description(str(fmu))
        self.vars = {v.name: v for v in self.md.modelVariables}
        d = extract(str(fmu), str(tmp / fmu.stem))
        self.fmu = FMU2Slave(guid=self.md.guid, unzipDirectory=d,
                             modelIdentifier=self.md.coSimulation.modelIdentifier, instanceName="t")
        self.fmu.instantiate()
        self.fmu.setupExperiment(startTime=0.0)

    def names(self, causality):
        return [v.name for v in self.md.modelVariables if v.causality == causality]

    def set(self, values: dict):
        for name, value in values.items():
            v = self.vars[name]
            if v.type == "Real":
                self.fmu.setReal([v.valueReference], [float(value)])
            elif v.type == "Integer":
                self.fmu.setInteger([v.valueReference], [int(value)])
            else:
                self.fmu.setBoolean([v.valueReference], [bool(value)])

    def get(self, names):
        return np.array(self.fmu.getReal([self.vars[n].valueReference for n in names]))

    def close(self):
        self.fmu.terminate()
        self.fmu.freeInstance()


def _random_state(desc, rng):
    return desc.q0 + rng.normal(0, 0.3, desc.n), rng.normal(0, 0.5, desc.n)


# --------------------------------------------------------------------------- FMU = CasADi function

@pytest.mark.slow
def test_controller_fmus_equal_their_casadi_functions(panda_fmus, tmp_path, record):
    desc = arm_description("panda")
    rng = np.random.default_rng(1)
    worst = {}
    for kind in ("rns", "os"):
        ctrl = SpatialTaskController(desc, kind)
        f = ctrl.function()
        s = Slave(panda_fmus[f"rnsfmu_panda_{kind}_controller"], tmp_path)
        c = np.array([p.value for p in ctrl.params])
        c[ctrl.names.index("kp_posture")] = 25.0
        c[ctrl.names.index("k_null")] = 2.0
        p = ctrl.arm.layout.values
        s.set(dict(zip(ctrl.names, c)))
        s.fmu.enterInitializationMode()
        s.fmu.exitInitializationMode()
        err = 0.0
        for _ in range(20):
            th, thd = _random_state(desc, rng)
            f_meas, f_des = rng.uniform(0, 20, 2)
            pd, vd, ad = rng.normal(0, 0.3, 3) + [0.3, 0, 0.5], rng.normal(0, 0.2, 3), rng.normal(0, 1, 3)
            base = rng.normal(0, 10, 6)
            inputs = {f"theta[{k}]": th[k - 1] for k in range(1, desc.n + 1)}
            inputs.update({f"theta_dot[{k}]": thd[k - 1] for k in range(1, desc.n + 1)})
            inputs.update({"f_meas": f_meas, "f_des": f_des})
            for name, vec in (("p_des", pd), ("v_des", vd), ("a_des", ad)):
                inputs.update({f"{name}_{a}": vec[i] for i, a in enumerate("xyz")})
            inputs.update({f"base_{w}_{a}": base[3 * j + i] for j, w in enumerate(("force", "moment"))
                           for i, a in enumerate("xyz")})
            s.set(inputs)
            y = s.get([n for n in s.names("output") if not n.startswith("integral_")])   # the state z: 0 here
            ref = np.concatenate([np.array(o).ravel() for o in f(th, thd, f_meas, pd, vd, ad, f_des, base, c, p)])
            err = max(err, rel(y, ref))
        s.close()
        worst[kind] = err
    record("Panda controller FMU vs CasADi", worst)
    assert max(worst.values()) < TOL_FMU, worst


@pytest.mark.slow
def test_plant_fmu_equals_its_casadi_functions(panda_fmus, tmp_path):
    desc = arm_description("panda")
    plant = TablePlant(desc)
    F = plant.functions()
    s = Slave(panda_fmus["rnsfmu_panda_plant"], tmp_path)
    rng = np.random.default_rng(2)
    th0, thd0 = _random_state(desc, rng)
    q = plant.values.copy()
    q[plant.names.index("friction.on")] = 1.0
    q[plant.names.index("surface.point_z")] = float(F["outputs"](np.r_[th0, thd0], np.zeros(7), q)[2][2]) + 0.003
    s.set(dict(zip(plant.names, q)))
    s.set({f"theta0[{k}]": th0[k - 1] for k in range(1, 8)})
    s.set({f"theta_dot0[{k}]": thd0[k - 1] for k in range(1, 8)})
    s.fmu.enterInitializationMode()
    s.fmu.exitInitializationMode()
    x = np.r_[th0, thd0]
    outs = s.names("output")
    for k in range(5):
        tau = rng.normal(0, 5, 7)
        s.set({f"tau[{j}]": tau[j - 1] for j in range(1, 8)})
        s.fmu.doStep(currentCommunicationPoint=k * 1e-3, communicationStepSize=1e-3)
        for _ in range(10):
            x = np.array(F["rk4"](x, tau, q, 1e-4)).ravel()
        y = s.get(outs)
        ref = np.concatenate([np.array(o).ravel() for o in F["outputs"](x, tau, q)])
        assert rel(y, ref) < TOL_FMU, (k, rel(y, ref))
    assert abs(s.get(["f_normal"])[0]) > 1.0                  # it was pressing
    s.close()


@pytest.mark.slow
def test_plant_fmu_equals_pinocchio_aba(panda_fmus, tmp_path, record):
    """Contact off (the table 10 m below), random piecewise-constant torques: the FMU's joint trajectory over 0.5 s
    equals RK4 at the same substep on Pinocchio's ABA of the URDF (fingers locked, built independently)."""
    pin = pytest.importorskip("pinocchio")
    desc = arm_description("panda")
    full = pin.buildModelFromUrdf(str(panda_urdf_path()))
    locked = [full.getJointId(n) for n in ("panda_finger_joint1", "panda_finger_joint2")]
    model = pin.buildReducedModel(full, locked, pin.neutral(full))
    model.gravity.linear = np.array([0.0, 0.0, -9.81])
    data = model.createData()
    plant = TablePlant(desc)
    s = Slave(panda_fmus["rnsfmu_panda_plant"], tmp_path)
    s.set({"surface.point_z": -10.0, "surface.unilateral": True})
    s.fmu.enterInitializationMode()
    s.fmu.exitInitializationMode()
    rng = np.random.default_rng(3)
    q, v = np.array(desc.q0, dtype=float), np.zeros(7)

    def f(q, v, tau):
        return v, pin.aba(model, data, q, v, tau)

    h, worst = 1e-4, 0.0
    outs = [f"theta[{k}]" for k in range(1, 8)] + [f"theta_dot[{k}]" for k in range(1, 8)]
    for k in range(500):
        tau = rng.normal(0, 3, 7) + pin.computeGeneralizedGravity(model, data, q)
        s.set({f"tau[{j}]": tau[j - 1] for j in range(1, 8)})
        s.fmu.doStep(currentCommunicationPoint=k * 1e-3, communicationStepSize=1e-3)
        for _ in range(10):
            k1 = f(q, v, tau)
            k2 = f(q + h / 2 * k1[0], v + h / 2 * k1[1], tau)
            k3 = f(q + h / 2 * k2[0], v + h / 2 * k2[1], tau)
            k4 = f(q + h * k3[0], v + h * k3[1], tau)
            q = q + h / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
            v = v + h / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
        worst = max(worst, rel(s.get(outs), np.r_[q, v]))
    assert s.get(["f_normal"])[0] == 0.0
    s.close()
    record("Panda plant FMU vs Pinocchio ABA + RK4, 0.5 s", {"max relative difference": worst})
    assert worst < 1e-9, worst
    assert np.linalg.norm(v) > 0.1                              # it really moved
    del plant


# --------------------------------------------------------------------------- the closed-loop identity

@pytest.mark.parametrize("kind", ["rns", "os"])
def test_task_acceleration_is_exact_when_the_wrench_is_the_reference(kind, record):
    """With the surface's wrench equal to w_ref = [f_ref n; 0] (and measured as it is: f_meas = f_ref, i.e.
    f_meas = f_des), the arm's TCP acceleration (J qdd + Jdot qd, qdd
    from the expanded fixed-base model, independent of the laws' recursive one) equals the task's reference:
    [P_t (a_des + kd (v_des - v) + kp (p_des - p)); -kd_rot omega - kp_rot e_R], for both laws and OS-C's
    null-space terms on (they must not enter the task)."""
    desc = arm_description("panda")
    arm = ArmModel(desc)
    F = arm.functions()
    ctrl = SpatialTaskController(desc, kind)
    law = ctrl.function()
    names = ctrl.names
    c = np.array([p.value for p in ctrl.params])
    c[names.index("kp_posture")], c[names.index("k_null")] = 25.0, 3.0
    c[names.index("k_rl")] = 1.0 if kind == "rns" else 0.0
    nrm = np.array([0.2, -0.1, 1.0])
    nrm /= np.linalg.norm(nrm)
    for i, a in enumerate("xyz"):
        c[names.index(f"surface.normal_{a}")] = nrm[i]
    p = arm.layout.values
    rng = np.random.default_rng(5)
    worst = 0.0
    for _ in range(15):
        th, thd = _random_state(desc, rng)
        f_des = rng.uniform(0, 20)
        f_meas = f_des                # measured = actual = reference (RNS-C's consistent F_B uses the measurement)
        pd, vd, ad = np.array([0.3, 0.0, 0.5]) + rng.normal(0, 0.1, 3), rng.normal(0, 0.2, 3), rng.normal(0, 1, 3)
        tau = np.array(law(th, thd, f_meas, pd, vd, ad, f_des, np.zeros(6), c, p)[0]).ravel()
        f_ref = f_des + c[names.index("kf")] * (f_des - f_meas)
        w = np.r_[f_ref * nrm, 0, 0, 0]
        qdd = np.array(F["fd"](th, thd, tau, w, p)).ravel()
        J = np.array(F["J6"](th, p))
        acc = J @ qdd + np.array(F["J6dot_qd"](th, thd, p)).ravel()
        pos, R = (np.array(x) for x in F["ee"](th, p))
        V = J @ thd
        Pt = np.eye(3) - np.outer(nrm, nrm)
        kp, kd, kpr, kdr = (c[names.index(k)] for k in ("kp", "kd", "kp_rot", "kd_rot"))
        a_ref = Pt @ (ad + kd * (vd - V[:3]) + kp * (pd - pos.ravel()))
        R0 = rpy_to_matrix([c[names.index(f"orient.{k}")] for k in ("roll", "pitch", "yaw")])
        E = R @ R0.T
        e_R = 0.5 * np.array([E[2, 1] - E[1, 2], E[0, 2] - E[2, 0], E[1, 0] - E[0, 1]])
        alpha_ref = -kdr * V[3:] - kpr * e_R
        worst = max(worst, rel(acc, np.r_[a_ref, alpha_ref]))
    record(f"{kind} task acceleration with w = w_ref", {"relative error": worst})
    assert worst < 1e-8, worst


def test_os_joint_space_gravity_holds_the_arm_still():
    """OS-C at rest on target with no contact force: with gravity_joint_space = 1 the arm does not accelerate
    (the printed (5), gravity_joint_space = 0, leaves the null-space part of g: the arm falls along its self-motion)."""
    desc = arm_description("panda")
    arm = ArmModel(desc)
    F = arm.functions()
    ctrl = SpatialTaskController(desc, "os")
    c = np.array([p.value for p in ctrl.params])
    p = arm.layout.values
    th = desc.q0
    pos = np.array(F["ee"](th, p)[0]).ravel()
    accel = {}
    for gjs in (1.0, 0.0):
        c[ctrl.names.index("gravity_joint_space")] = gjs
        tau = np.array(ctrl.function()(th, np.zeros(7), 0.0, pos, np.zeros(3), np.zeros(3), 0.0, np.zeros(6), c,
                                       p)[0]).ravel()
        accel[gjs] = np.linalg.norm(np.array(F["fd"](th, np.zeros(7), tau, np.zeros(6), p)).ravel())
    assert accel[1.0] < 1e-9 and accel[0.0] > 0.1, accel      # the design page quotes 0.58 rad/s^2


def test_orientation_target_round_trip():
    for rpy in ([math.pi, 0, 0], [0.3, -0.4, 1.2], [-2.0, 1.0, 0.1]):
        assert np.allclose(matrix_to_rpy(rpy_to_matrix(rpy)), rpy)


# --------------------------------------------------------------------------- the path

def test_path_circle_closes_and_derivatives_are_exact():
    segs = [dict(kind="arc", duration=4.0, a=0.1, b=0.0, angle=2 * math.pi), dict(kind="pause", duration=0.5),
            dict(kind="line", duration=2.0, a=0.0, b=0.1)]
    params = path_parameters(start=(0.3, 0.0, 0.5), segments=segs, t_start=1.0)
    w = np.array([p.value for p in params])
    f = build_path()
    pos = lambda t: np.array(f(t, w)[0]).ravel()                   # noqa: E731
    assert np.allclose(pos(0.0), [0.3, 0, 0.5]) and np.allclose(pos(3.0), [0.5, 0, 0.5])
    assert np.allclose(pos(5.2), [0.3, 0, 0.5], atol=1e-15) and np.allclose(pos(9.0), [0.3, 0.1, 0.5])
    assert pos(2.0)[1] < 0                                          # counter-clockwise seen from above (+z)
    for t in (2.1, 3.7, 6.2):
        e = 1e-6
        v = np.array(f(t, w)[1]).ravel()
        a = np.array(f(t, w)[2]).ravel()
        assert np.allclose((pos(t + e) - pos(t - e)) / (2 * e), v, atol=1e-8)
        dv = (np.array(f(t + e, w)[1]) - np.array(f(t - e, w)[1])).ravel() / (2 * e)
        assert np.allclose(dv, a, atol=1e-7)
    assert float(f(0.5, w)[3]) == pytest.approx(5.0) and float(f(2.0, w)[3]) == 10.0


# --------------------------------------------------------------------------- engines

SHORT = dict(stop_time=1.5)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["panda-rns21", "panda-os-posture"])
def test_engines_equal_the_spatial_reference(name, panda_fmus, tmp_path, record):
    s = load_scenario(name, **SHORT)
    ref = spatial_study.simulate(s, progress=False)
    ref_d = spatial_study.simulate(s, delay=True, progress=False)
    path = engines.pack(s, FMU_DIR, tmp_path)
    scale = np.maximum(1.0, np.max(np.abs(ref.data), axis=0))
    runs = {"fmpy gauss-seidel": (engines.run_ssp(path, "gauss-seidel"), ref),
            "fmpy jacobi": (engines.run_ssp(path, "jacobi"), ref_d),
            "libcosim": (engines.run_ssp_libcosim(path), ref_d)}
    worst = {}
    for what, (t, r) in runs.items():
        assert t.columns == r.columns and t.data.shape == r.data.shape, what
        err = np.max(np.abs(t.data - r.data), axis=0) / scale
        worst[what] = float(err.max())
        assert err.max() < TOL_ENGINE, f"{what}: {r.columns[int(np.argmax(err))]} differs by {err.max():.3g}"
    record(f"{name} engines vs reference (relative to max(1, |column|))", worst)
    m = spatial_study.compute_metrics(ref, s)
    assert m["finite"] == 1.0 and m["max_position_error"] < 1e-4 and m["max_orientation_error"] < 1e-3


def test_spatial_scenarios_resolve():
    names = scenario_names("spatial")
    assert {"panda-os", "panda-os-taskgravity", "panda-os-posture", "panda-rns", "panda-rns21",
            "panda-rns23"} <= set(names)
    for n in names:
        s = load_scenario(n)
        assert s.family == "spatial" and s.n_samples == 15000
        assert spatial_study.check_times(s) == pytest.approx([5.25, 9.75, 14.25])
    s = load_scenario("panda-rns", **{"model.base.mass": 100.0})
    assert s.p[s.plant_names.index("base.mass")] == 100.0 and s.q[s.plant_names.index("base.mass")] == 1e4


@pytest.mark.slow
def test_cli_build_arm_packs_the_spatial_scenarios(panda_fmus, tmp_path):
    from rnsfmu.cli import main
    fmu_dir = tmp_path / "fmus"
    fmu_dir.mkdir()
    for path in panda_fmus.values():                 # reuse the session's FMUs: only the packing is new
        shutil.copytree(path.parent / path.stem, fmu_dir / path.stem)
        shutil.copy(path, fmu_dir / path.name)
    assert main(["build", "--arm", "panda", "--platforms", "linux64", "--out", str(tmp_path)]) == 0
    panda = {n for n in scenario_names("spatial") if load_scenario(n).arm == "panda"}     # not the FR3's
    assert {p.stem for p in (tmp_path / "ssp").glob("*.ssp")} == panda
    assert main(["build", "--arm", "nosuch", "--out", str(tmp_path)]) == 2


# --------------------------------------------------------------------------- singular configurations

WRIST_SINGULAR = np.array([0.0, -0.7854, 0.0, -2.3562, math.pi / 2, -0.20497524, 0.0])   # sigma_min(J) ~ 2e-10


@pytest.mark.parametrize("kind", ["rns", "os"])
def test_laws_degrade_at_singular_configurations(kind):
    """The stretched arm (theta = 0, where importers start the inputs) and a wrist singularity: finite torques,
    damping flagged; at the study's start pose the damping is exactly off."""
    desc = arm_description("panda")
    ctrl = SpatialTaskController(desc, kind)
    f = ctrl.function()
    c = np.array([p.value for p in ctrl.params])
    p = ctrl.arm.layout.values
    names = f.name_out()
    J = ArmModel(desc).functions()["J6"]
    assert np.linalg.svd(np.array(J(WRIST_SINGULAR, p)), compute_uv=False)[-1] < 1e-8
    for th, singular in ((np.zeros(7), True), (WRIST_SINGULAR, True), (desc.q0, False)):
        out = dict(zip(names, f(th, 0.1 * np.ones(7), 5.0, np.array([0.3, 0.0, 0.48]), np.zeros(3), np.zeros(3), 5.0,
                                np.zeros(6), c, p)))
        tau = np.array(out["tau"]).ravel()
        assert np.all(np.isfinite(tau)) and np.abs(tau).max() < 1e4, (th, tau)
        assert float(out["damping_active"]) == float(singular) and (float(out["damping_factor"]) > 0.5) == singular


@pytest.mark.slow
def test_controller_fmu_at_the_stretched_arm_returns_ok(panda_fmus, tmp_path):
    """All inputs 0 (what fmpy's simulate_ssp and FMU containers start with): fmi2OK and finite torques."""
    for kind in ("rns", "os"):
        s = Slave(panda_fmus[f"rnsfmu_panda_{kind}_controller"], tmp_path)
        s.fmu.enterInitializationMode()
        s.fmu.exitInitializationMode()
        s.set({name: 0.0 for name in s.names("input")})
        tau = s.get([f"tau[{k}]" for k in range(1, 8)])
        assert np.all(np.isfinite(tau)) and s.get(["damping_active"])[0] == 1.0
        s.close()


def test_torque_saturation_clips_and_flags():
    desc = arm_description("panda")
    ctrl = SpatialTaskController(desc, "rns")
    f = ctrl.function()
    c = np.array([p.value for p in ctrl.params])
    assert [c[ctrl.names.index(f"tau_max[{k}]")] for k in range(1, 8)] == [87.0] * 4 + [12.0] * 3   # URDF efforts
    p = ctrl.arm.layout.values
    args = (desc.q0, np.zeros(7), 0.0, np.array([0.3, 0.0, 0.48]), np.zeros(3), np.zeros(3), 0.0, np.zeros(6))
    free = np.array(f(*args, c, p)[0]).ravel()
    c[ctrl.names.index("saturate")] = 1.0
    for k in range(1, 8):
        c[ctrl.names.index(f"tau_max[{k}]")] = 5.0
    out = dict(zip(f.name_out(), f(*args, c, p)))
    tau = np.array(out["tau"]).ravel()
    assert np.allclose(tau, np.clip(free, -5, 5)) and float(out["saturated"]) == 1.0 and np.abs(free).max() > 5


def test_analyze_refuses_a_spatial_scenario(capsys, tmp_path):
    from rnsfmu.cli import main
    assert main(["analyze", "panda-rns", "--out", str(tmp_path)]) == 2
    assert "is spatial" in capsys.readouterr().err
