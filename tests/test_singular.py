"""Singular configurations: the planar laws degrade (damped inverses), they do not fail (issue 10, item 2).

* the CasADi laws at the stretched arm theta = 0 and at other singular poses: finite outputs, ``damping_active``;
* along every planar study path the damping is off and the torque is bit-identical to the undamped law
  (``damping.threshold`` = 0; checked once against the law before the damping, commit d04ebd9, bit for bit too);
* the controller FMUs at theta = 0, theta_dot = 0, every other input 0: fmi2OK, finite torques;
* fmpy's own ``simulate_ssp`` and a container FMU of fmu-manipulation-toolbox run the study .ssp to 6 s.
"""
from __future__ import annotations

import math
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

import rnsfmu.plant as P
from rnsfmu.controller import OUTPUTS, Controller
from rnsfmu.numpy_laws import PlanarArm, law as numpy_law
from rnsfmu.families.planar.study import controller_function, sample_function, simulate
from rnsfmu.scenarios import load_scenario, scenario_names
from rnsfmu.families.planar import system as study
from rnsfmu.families.planar.system import build_ssp
from helpers import container_fmu, explicit_parameter_set, simulate_in_child

STRETCHED = [0.0, 0.0, 0.0]
SINGULAR = {"stretched": STRETCHED, "stretched, turned": [0.7, 0.0, 0.0], "folded elbow": [0.5, math.pi, 0.0],
            "folded wrist": [0.3, 0.0, math.pi]}
LAWS = [("os", {}), ("rns", {}), ("rns", {"k_rl": 1.0, "k_null": 1.0}), ("rns", {"dyn_consistent": 1.0}),
        ("rns", {"fb_mode": 1.0}), ("rns", {"fb_mode": 2.0})]
PLANAR = scenario_names("planar")
OFF = {"damping.threshold": 0.0}


@pytest.fixture(scope="module")
def arm():
    return P.ArmModel(P.paper_arm())


def _outputs(f, th, thd, rest, c, p):
    return {k: np.array(v).ravel() for k, v in zip(OUTPUTS, f(th, thd, *rest, c, p))}


@pytest.mark.parametrize("kind, options", LAWS)
@pytest.mark.parametrize("pose", list(SINGULAR))
def test_law_is_finite_and_flags_the_damping_at_singular_poses(arm, kind, options, pose, record):
    """J (and M_Al) lose rank at these poses: cond(J M^-1 J^T) and cond(M_Al M_Al^T) are >= 1e16 (numerically
    infinite; the diagnostics are capped at COND_MAX = 1e16). Undamped, the law is NaN at theta = 0 and at the
    others whatever a rounding-level determinant gives (measured 5e2 .. 7e6 N m); damped, every output is finite,
    the damping flag is set, the factor is 1 and |tau| < 1e4 N m (< 1e5 N m with the inverse (24))."""
    ctrl = Controller(arm, kind)
    f, p = ctrl.function(), arm.layout.values
    th = np.asarray(SINGULAR[pose])
    rng = np.random.default_rng(5)
    cases = [(np.zeros(3), (0.0, 0.0, 0.0, 0.0, 0.0, np.zeros(2)))]
    cases += [(rng.normal(0, 0.5, 3), (rng.uniform(0, 20), rng.normal(0, 0.05), rng.normal(0, 0.2),
                                       rng.normal(0, 0.5), rng.uniform(0, 20), rng.normal(0, 50, 2)))
              for _ in range(5)]
    worst = 0.0
    for thd, rest in cases:
        o = _outputs(f, th, thd, rest, ctrl.vector(**options), p)
        assert all(np.all(np.isfinite(v)) for v in o.values()), (pose, o)
        assert o["damping_active"][0] == 1.0 and o["damping_factor"][0] == pytest.approx(1.0, abs=1e-9)
        assert o["cond_mobility"][0] >= 1e15 and o["cond_coupling"][0] >= 1e15
        worst = max(worst, np.abs(o["tau"]).max())
    assert worst < 1e4 if kind == "os" or not options.get("dyn_consistent") else worst < 1e5
    undamped = np.array(f(th, np.zeros(3), *cases[0][1], ctrl.vector(**options, **OFF), p)[0]).ravel()
    if pose == "stretched":
        assert not np.any(np.isfinite(undamped))
    record(f"{kind} {options} at {pose}", {"max |tau| damped": worst, "max |tau| undamped": np.abs(undamped).max()})


@pytest.mark.parametrize("kind", ["rns", "os"])
def test_stretched_arm_torque(arm, kind):
    """The torque at theta = 0, theta_dot = 0 and every other input 0 (what an importer that starts connected
    inputs at 0 evaluates first), with the default damping: RNS-C (69.59, 124.32, 126.52) N m, OS-C
    (-190.68, -127.12, -63.56) N m (measured)."""
    ctrl = Controller(arm, kind)
    o = _outputs(ctrl.function(), np.zeros(3), np.zeros(3), (0, 0, 0, 0, 0, np.zeros(2)), ctrl.values,
                 arm.layout.values)
    expected = {"rns": [69.5879, 124.3246, 126.5232], "os": [-190.6845, -127.1230, -63.5615]}[kind]
    np.testing.assert_allclose(o["tau"], expected, atol=1e-3)


@pytest.mark.parametrize("kind, options", [("os", {}), ("rns", {}), ("rns", {"dyn_consistent": 1.0})])
def test_torque_is_bounded_and_continuous_towards_the_singularity(arm, kind, options):
    """theta = (0, d, d), d from 0.3 rad to 0: the damped torque stays bounded (peak measured 1.1e4 N m for OS-C at
    d = 0.038, 1.0e4 N m for RNS-C at d = 0.07, where the damping sets in; (24) 6e5 N m at d = 6.5e-4: the eigenvalue
    ratio of M_Al M_l^-1 M_Al^T falls only as ~2.4e3 d^2, that of M_Al M_Al^T as ~0.1 d^2, so with the same threshold
    (24)'s damping acts much closer to the singularity) and tends to the value at d = 0; undamped it grows like
    1/d^2 (3.9e9 N m at d = 1e-7) and is NaN at d = 0."""
    ctrl = Controller(arm, kind)
    ds = np.r_[np.geomspace(0.3, 1e-10, 300), 0.0]
    m = len(ds)
    fm = ctrl.function().map(m)
    th = np.stack([np.zeros(m), ds, ds])
    thd = np.tile([[0.1], [-0.2], [0.3]], m)
    p = np.tile(arm.layout.values[:, None], m)

    def tau(**extra):
        c = np.tile(ctrl.vector(**options, **extra)[:, None], m)
        return np.array(fm(th, thd, 5.0, 0.01, 0.1, 0.2, 5.0, np.zeros((2, m)), c, p)[0])

    damped, undamped = tau(), tau(**OFF)
    assert np.all(np.isfinite(damped))
    bound = 1e6 if options.get("dyn_consistent") else 2e4
    assert np.abs(damped).max() < bound
    gap = np.abs(damped[:, :-1] - damped[:, -1:]).max(axis=0) / np.abs(damped[:, -1]).max()
    assert np.all(np.diff(gap[-50:]) < 0) and gap[-1] < 1e-3    # -> tau(0) (measured gap at 1e-10: 2e-7 .. 2e-4)
    assert not np.all(np.isfinite(undamped[:, -1])) and np.abs(undamped[:, -2]).max() > 1e10


def test_numpy_copy_follows_the_damping(arm):
    """rnsfmu.numpy_laws (independent code) gives the damped torques of the CasADi laws at singular poses and
    on the approach to them (F_B consistent, delayed and zero)."""
    np_arm = PlanarArm([1, 1, 1], [0.5] * 3, [10] * 3, [0.83] * 3, 1.0e4)
    rng = np.random.default_rng(9)
    poses = list(SINGULAR.values()) + [[0.0, 0.02, 0.02], [0.4, 0.05, -0.03], [0.0, 0.3, 0.3]]
    for kind, options in [("os", {}), ("os", {"k_null": 1.0}), ("rns", {}), ("rns", {"k_null": 1.0, "k_rl": 1.0}),
                          ("rns", {"fb_mode": 1}), ("rns", {"fb_mode": 2})]:
        ctrl = Controller(arm, kind)
        f, c = ctrl.function(), ctrl.vector(**options)
        gains = {k: c[ctrl.index[k]] if k in ctrl.index else 0.0
                 for k in ("kp", "kd", "kf", "k_null", "k_rl", "fb_mode")}
        surface = dict(centre=c[[ctrl.index["surface.centre_x"], ctrl.index["surface.centre_z"]]],
                       radius=c[ctrl.index["surface.radius"]], origin_angle=c[ctrl.index["surface.origin_angle"]],
                       convex=bool(c[ctrl.index["surface.convex"]]))
        damping = (c[ctrl.index["damping.threshold"]], c[ctrl.index["damping.max"]])
        for th in poses:
            thd = rng.uniform(-1, 1, 3)
            r = rng.uniform(-1, 1, 7)
            args = (np.asarray(th, float), thd, 5 + r[0], 0.05 * r[1], 0.2 * r[2], r[3], 8 + r[4], 100 * r[5:7])
            tau = np.array(f(*args, c, arm.layout.values)[0]).ravel()
            tau_np = numpy_law(kind, np_arm, *args, gains, surface, damping)
            np.testing.assert_allclose(tau_np, tau, rtol=1e-8, atol=1e-8 * np.abs(tau).max())


# --------------------------------------------------------------------------- the studies are untouched

@pytest.mark.parametrize("name", PLANAR)
def test_damping_is_off_along_the_study_paths(name):
    """Every sample of the planar studies (Gauss-Seidel and Jacobi timing): damping_active = damping_factor = 0 and
    the torque is bit-identical to the undamped law (threshold 0) and to the recorded run. The studies reach
    cond(J M^-1 J^T) <= 9.41 and cond(M_Al M_Al^T) <= 67.7 (eigenvalue ratios >= 0.1 and >= 0.0148, the threshold
    is 1e-3), so their tables and figures do not change."""
    s = load_scenario(name)
    f = controller_function(s.controller, s.arm)
    ci = list(s.controller_names)
    c_off = np.array(s.c, float)
    c_off[ci.index("damping.threshold")] = 0.0
    for delay in (False, True):
        tab = simulate(s, delay=delay, progress=False)
        m = len(tab)
        th = np.stack([tab[f"theta[{k}]"] for k in (1, 2, 3)])
        thd = np.stack([tab[f"theta_dot[{k}]"] for k in (1, 2, 3)])
        args = (th, thd, tab["f_normal"][None], tab["x_des"][None], tab["v_des"][None], tab["a_des"][None],
                tab["f_des"][None], np.stack([tab["base_force_x"], tab["base_force_z"]]))
        p = np.tile(np.asarray(s.p)[:, None], m)
        on = dict(zip(OUTPUTS, f.map(m)(*args, np.tile(np.asarray(s.c)[:, None], m), p)))
        off = dict(zip(OUTPUTS, f.map(m)(*args, np.tile(c_off[:, None], m), p)))
        assert np.all(np.array(on["damping_active"]) == 0) and np.all(np.array(on["damping_factor"]) == 0)
        assert np.array_equal(np.array(on["tau"]), np.array(off["tau"]))
        assert np.array_equal(np.array(on["tau"]), np.stack([tab[f"tau_cmd[{k}]"] for k in (1, 2, 3)]))
        assert np.array(on["cond_mobility"]).max() < 10 and np.array(on["cond_coupling"]).max() < 70


# --------------------------------------------------------------------------- the FMUs and the importers

class _Slave:
    def __init__(self, fmu, tmp):
        from fmpy import extract, read_model_description
        from fmpy.fmi2 import FMU2Slave
        self.md = read_model_description(str(fmu))
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.outputs = [v.name for v in self.md.modelVariables if v.causality == "output"]
        self.fmu = FMU2Slave(guid=self.md.guid, unzipDirectory=extract(str(fmu), str(tmp)),
                             modelIdentifier=self.md.coSimulation.modelIdentifier, instanceName="singular")
        self.fmu.instantiate()

    def set(self, values: dict):
        self.fmu.setReal([self.vr[k] for k in values], [float(v) for v in values.values()])

    def get(self, names=None):
        names = names or self.outputs
        return dict(zip(names, self.fmu.getReal([self.vr[n] for n in names])))


@pytest.mark.parametrize("kind", ["rns", "os"])
def test_controller_fmu_at_the_stretched_arm(fmus, tmp_path, kind, arm):
    """The controller FMU with theta = 0, theta_dot = 0 and every other input 0, read in Initialization Mode (as
    libcosim does) and in Step Mode (fmpy raises on any status but fmi2OK): finite outputs equal to the CasADi
    law (1e-12), damping_active = 1; then a regular pose clears the flag."""
    s = _Slave(fmus[f"rnsfmu_{kind}_controller"], tmp_path)
    inputs = [v.name for v in s.md.modelVariables if v.causality == "input"]
    ctrl = Controller(arm, kind, surface=P.PlantSystem(arm.desc).surface_model())   # the FMU's defaults
    ref = np.concatenate([np.array(v).ravel() for v in ctrl.function()(
        np.zeros(3), np.zeros(3), 0, 0, 0, 0, 0, np.zeros(2), ctrl.values, arm.layout.values)])
    s.fmu.setupExperiment(startTime=0.0)
    s.fmu.enterInitializationMode()
    s.set(dict.fromkeys(inputs, 0.0))
    for mode in ("initialization", "step"):
        y = s.get()
        values = np.array(list(y.values()))
        assert np.all(np.isfinite(values)), (mode, y)
        np.testing.assert_allclose(values, ref, rtol=1e-12, atol=1e-12 * np.abs(ref).max())
        assert y["damping_active"] == 1.0
        if mode == "initialization":
            s.fmu.exitInitializationMode()
    s.fmu.doStep(0.0, 1e-3)
    s.set({f"theta[{k}]": v for k, v in enumerate(arm.desc.q0, start=1)})
    y = s.get()
    assert y["damping_active"] == 0.0 and y["damping_factor"] == 0.0
    s.fmu.terminate()
    s.fmu.freeInstance()


@pytest.fixture(scope="module")
def study_ssp(fmus, tmp_path_factory):
    d = tmp_path_factory.mktemp("singular_ssp")
    fmu_dir = Path(next(iter(fmus.values()))).parent
    return {name: build_ssp(name, fmu_dir, d) for name in ("study1-rns", "study1-os")}


def _fmpy_start_reference(s):
    """The reference loop (refsim.sample_function) driven as fmpy's simulate_ssp drives the FMUs: Jacobi with
    every connector 0 before the first step, i.e. zero torque over [t_0, t_1], over [t_1, t_2] the torque the
    controller computed from all-zero inputs (theta = 0), then tau_cmd_{k-1} over [t_k, t_k+1]. Returns the state
    x_k (N + 1, 2n) and tau_cmd_k."""
    n = 3
    fn = sample_function(s.controller, s.n_substeps, s.n_waypoints, s.arm)
    law = controller_function(s.controller, s.arm)
    tau_zero = law(np.zeros(n), np.zeros(n), 0, 0, 0, 0, 0, np.zeros(2), s.c, s.p)[0]
    q, c, w = ca.DM(np.asarray(s.q)), ca.DM(np.asarray(s.c)), ca.DM(np.asarray(s.w))
    T, h = s.sampling_period, s.sampling_period / s.n_substeps
    x, tau_prev, cmd = ca.DM(np.asarray(s.x0)), ca.DM.zeros(n), ca.DM.zeros(n)
    xs, cmds = np.zeros((s.n_samples + 1, 2 * n)), np.zeros((s.n_samples + 1, n))
    for k in range(s.n_samples + 1):
        _, x_next, tau, tau_cmd = fn(x, tau_prev, tau_zero if k == 1 else cmd, 1.0, k * T, q, c, w, h)
        xs[k], cmds[k] = np.array(x).ravel(), np.array(tau_cmd).ravel()
        x, tau_prev, cmd = x_next, tau, tau_cmd
    return xs, cmds


@pytest.mark.parametrize("name", ["study1-rns", "study1-os"])
def test_fmpy_simulate_ssp_runs_the_study(study_ssp, name, record):
    """fmpy's own simulate_ssp ignores the .ssv bindings (so they are passed as a parameter set named
    'component.parameter'), starts EVERY connector at 0.0 and steps all components on the previous step's
    connector values (Jacobi, no propagation of initial outputs): at t = 0 the controller sees theta = 0, the
    stretched singular arm. It used to stop there (fmi2Error, non-finite torque); now it runs the 6 s.

    Its row k holds the plant's outputs after the step, at t_{k+1}. Compared with our loop driven with the same
    start (``_fmpy_start_reference``) it agrees to ~1e-13 rad (measured 8e-14 RNS-C, 1e-13 OS-C) and the torques
    to 1e-9 N m. Compared with our Jacobi reference (tau_cmd_0 applied over [t_0, t_1] and [t_1, t_2], the master
    propagating the initial outputs) it differs by the start only: the 1 ms of zero torque and the 1 ms of the
    stretched-arm torque (~125 N m, RNS-C) kick the arm; the task loop absorbs the kick (EE position within 1.5 mm
    at first, 1.2e-5 m after 1 s, 2e-7 m (RNS-C) / 2e-6 m (OS-C) at 6 s; normal force within 5e-4 N after 0.1 s),
    but the null-space (self-motion) part of the kick is not controlled (k_null = 0 in the studies): the joint
    angles end 0.14 rad (RNS-C) / 0.12 rad (OS-C) away from ours.
    """
    from fmpy.ssp.simulation import simulate_ssp
    s = load_scenario(name)
    path = study_ssp[name]
    res = simulate_ssp(str(path), stop_time=s.stop_time, step_size=s.sampling_period,
                       parameter_set=explicit_parameter_set(path))
    assert len(res) == s.n_samples and res["time"][-1] == pytest.approx(s.stop_time - s.sampling_period)
    assert all(np.all(np.isfinite(res[c])) for c in res.dtype.names)
    th = np.stack([res[f"plant.theta[{k}]"] for k in (1, 2, 3)], 1)
    thd = np.stack([res[f"plant.theta_dot[{k}]"] for k in (1, 2, 3)], 1)
    cmd = np.stack([res[f"controller.tau[{k}]"] for k in (1, 2, 3)], 1)
    xs, cmds = _fmpy_start_reference(s)
    assert np.abs(th - xs[1:, :3]).max() < 1e-9 and np.abs(thd - xs[1:, 3:]).max() < 1e-8
    assert np.abs(cmd[1:] - cmds[1:-1]).max() < 1e-7 * max(1.0, np.abs(cmds).max())
    flag = res["controller.damping_active"]            # row 0: the controller saw theta = 0
    assert flag[0] == 1.0 and not flag[1:].any()
    ref = simulate(s, delay=True, progress=False)
    ee = np.stack([res["plant.ee_x"] - ref["ee_x"][1:], res["plant.ee_z"] - ref["ee_z"][1:]], 1)
    ee_err = np.linalg.norm(ee, axis=1)
    f_err = np.abs(res["plant.f_normal"] - ref["f_normal"][1:])
    joint = np.abs(th[-1] - np.stack([ref[f"theta[{k}]"] for k in (1, 2, 3)], 1)[-1]).max()
    assert ee_err.max() < 5e-3 and ee_err[1000:].max() < 1e-4 and ee_err[-1] < 1e-5
    assert f_err[100:].max() < 2e-3
    record(f"simulate_ssp {name}", {"|theta - same-start ref|": np.abs(th - xs[1:, :3]).max(),
                                    "|ee - Jacobi ref| after 1 s": ee_err[1000:].max(), "at 6 s": ee_err[-1],
                                    "|theta - Jacobi ref| at 6 s": joint})


@pytest.mark.parametrize("name", ["study1-rns", "study1-os"])
def test_fmu_container_runs_the_study(study_ssp, tmp_path, name):
    """The container FMU of the study run by fmpy.simulate_fmu for 6 s at 1 ms. The container cuts the loop
    controller -> plant -> controller before the controller and initialises it with its linked inputs at 0 (its
    link buffers, not the FMU's start values): the controller is evaluated at theta = 0 in fmi2ExitInitializationMode
    (the undamped law's FMU returned fmi2Error there, checked with the FMUs of commit d04ebd9). Then it propagates
    the plant's initial outputs and steps the FMUs in parallel (Jacobi), so the run equals our Jacobi reference
    (measured 5e-14 rad, 6e-11 N)."""
    s = load_scenario(name)
    fmu = container_fmu(study_ssp[name], tmp_path, s.sampling_period, study.fmu_identifiers(s.controller),
                        study.parameter_values(s))
    # in a fresh process: the container dlopens embedded FMU libraries named like the ones this test session has
    # loaded already (rnsfmu_plant.so, ...); in the full suite that crashed fmi2Instantiate (segmentation fault)
    res = simulate_in_child(fmu, s.stop_time, s.sampling_period, tmp_path / "result.npy")
    assert len(res) == s.n_samples + 1 and res["time"][-1] == pytest.approx(s.stop_time)
    assert all(np.all(np.isfinite(res[c])) for c in res.dtype.names)
    th = np.stack([res[f"rnsfmu_plant.theta[{k}]"] for k in (1, 2, 3)], 1)
    ref = simulate(s, delay=True, progress=False)
    assert np.abs(th - np.stack([ref[f"theta[{k}]"] for k in (1, 2, 3)], 1)).max() < 1e-9
    assert np.abs(res["rnsfmu_plant.f_normal"] - ref["f_normal"]).max() < 1e-8
