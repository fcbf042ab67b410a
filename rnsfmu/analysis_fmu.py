"""The sampled loop's Jacobians assembled from the FMUs, as an FMI 2.0 co-simulation importer gets them.

What is exact and what is differenced
-------------------------------------
* Controller FMU (no state, direct feedthrough): d tau / d(theta, theta_dot, f_meas, x_des, v_des,
  a_des, f_des, base_force) by ``fmi2GetDirectionalDerivative`` in Step Mode: EXACT (the FMU's
  generated AD code).
* Plant FMU, measurement: the outputs theta, theta_dot, f_normal depend on the internal state only,
  and in Initialization Mode that state is init(p) = [theta0; theta_dot0; 0]. So d f_normal / d x
  (and d theta / d x = I) are the directional derivatives of these initial unknowns w.r.t. the
  parameters theta0[i], theta_dot0[i] (ModelStructure/InitialUnknowns lists them): EXACT.
* Plant FMU, the step x_{k+1} = Phi(x_k, tau) over one communication step (and the base force
  after it, for the "delayed" F_B): FMI 2.0 CS offers no derivative of a state after fmi2DoStep
  w.r.t. the state before it or the input held over it, and the FMU state of fmi2GetFMUstate is
  opaque (it cannot be perturbed). The importer's route used here: a fresh start of the same
  instance (fmi2Reset) with the parameters theta0, theta_dot0 = x_k +- delta e_i, one fmi2DoStep
  of T with tau held, and the outputs theta, theta_dot (which ARE the state) read after it;
  likewise tau +- eps e_j. Central differences with one Richardson extrapolation (steps h and h/2):
  DIFFERENCED, truncation O(h^4) plus rounding ~ eps |x| / h.

``fmu_parts`` returns these pieces, ``casadi_parts`` the same pieces from the CasADi functions, and
``assemble`` builds the loop's A, B from either (the loop state of ``analysis.LoopStructure``).
"""
from __future__ import annotations

import functools

import casadi as ca
import numpy as np

from .analysis import AnalysisError, LoopStructure, loop_structure, substeps
from .controller.laws import Controller
from .families.planar.study import controller_function
from .scenarios import Scenario, plant_system
from .ssp import instance

CTRL_INPUTS = ["theta[1]", "theta[2]", "theta[3]", "theta_dot[1]", "theta_dot[2]", "theta_dot[3]", "f_meas",
               "x_des", "v_des", "a_des", "f_des", "base_force_x", "base_force_z"]
STATE_STEP = 1e-4          # rad, rad/s: central-difference step of the plant state (then h/2)
TORQUE_STEP = 1e-1         # N m


class FmuInstance(instance.FmuInstance):
    """One FMI 2.0 CS instance of an FMU file (``FmuInstance.open(path, name)``, ``ssp.instance``): name -> value
    reference maps, typed setters; a variable it lacks is an AnalysisError."""

    error = AnalysisError


def _plant_params(scenario: Scenario, x) -> dict:
    n = len(scenario.theta0)
    p = dict(zip(scenario.plant_names, map(float, scenario.q)))
    p.update({f"theta0[{i + 1}]": float(x[i]) for i in range(n)})
    p.update({f"theta_dot0[{i + 1}]": float(x[n + i]) for i in range(n)})
    p["substep"] = float(scenario.substep)
    return p


def _controller_params(scenario: Scenario) -> dict:
    arm = plant_system(scenario.arm).arm
    p = dict(zip(scenario.controller_names, map(float, scenario.c)))
    p.update(dict(zip(arm.layout.names if hasattr(arm.layout, "names") else
                      [q.name for q in arm.layout.parameters], map(float, scenario.p))))
    return p


def fmu_parts(scenario: Scenario, z, r, fmus: dict, delay: bool | None = None, state_step: float = STATE_STEP,
              torque_step: float = TORQUE_STEP) -> dict:
    """The pieces of the loop's Jacobian from the plant and controller FMUs (module docstring)."""
    st = loop_structure(scenario, delay)
    n = st.n
    z = np.asarray(z, float)
    x = z[:2 * n]
    sl_bf, sl_u = st.slices()
    bf = z[sl_bf] if st.fb_delayed else np.zeros(2)
    T = scenario.sampling_period
    ths = [f"theta[{i}]" for i in range(1, n + 1)] + [f"theta_dot[{i}]" for i in range(1, n + 1)]
    x0s = [f"theta0[{i}]" for i in range(1, n + 1)] + [f"theta_dot0[{i}]" for i in range(1, n + 1)]
    taus = [f"tau[{i}]" for i in range(1, n + 1)]
    plant = FmuInstance.open(fmus["rnsfmu_plant"], "analysis_plant")
    ctrl = FmuInstance.open(fmus[f"rnsfmu_{scenario.controller}_controller"], "analysis_controller")
    try:
        # measurement: exact, Initialization Mode, w.r.t. the parameters theta0 / theta_dot0
        plant.start(_plant_params(scenario, x), leave_init=False)
        f_meas = float(plant.get(["f_normal"])[0])
        dmeas = np.column_stack([plant.derivative(ths + ["f_normal"], k) for k in x0s])
        plant.fmu.exitInitializationMode()
        # controller: exact, Step Mode, w.r.t. its inputs
        ctrl.start(_controller_params(scenario))
        u = np.concatenate([x, [f_meas], np.asarray(r, float), bf])
        ctrl.set(dict(zip(CTRL_INPUTS, u)))
        tau = ctrl.get(taus)
        dctrl = np.column_stack([ctrl.derivative(taus, k) for k in CTRL_INPUTS])
        applied = z[sl_u] if st.delay else tau

        def step(xv, tv):
            plant.start(_plant_params(scenario, xv))
            plant.set(dict(zip(taus, tv)))
            plant.fmu.doStep(0.0, T)
            return plant.get(ths + ["base_force_x", "base_force_z"])

        def central(fun, v0, h):
            cols = []
            for i in range(v0.size):
                e = np.zeros(v0.size)
                e[i] = h[i]
                d1 = (fun(v0 + e) - fun(v0 - e)) / (2 * h[i])
                d2 = (fun(v0 + e / 2) - fun(v0 - e / 2)) / h[i]
                cols.append((4 * d2 - d1) / 3)         # Richardson: O(h^4)
            return np.column_stack(cols)

        y0 = step(x, applied)
        hx = np.full(2 * n, state_step)
        hu = np.full(n, torque_step)
        dstep_x = central(lambda v: step(v, applied), x, hx)
        dstep_u = central(lambda v: step(x, v), np.asarray(applied, float), hu)
    finally:
        plant.close()
        ctrl.close()
    return {"structure": st, "C_theta": dctrl[:, :n], "C_theta_dot": dctrl[:, n:2 * n], "C_f": dctrl[:, 2 * n:2 * n + 1],
            "C_r": dctrl[:, 2 * n + 1:2 * n + 5], "C_bf": dctrl[:, 2 * n + 5:], "meas_x": dmeas,
            "Phi_x": dstep_x[:2 * n], "Phi_u": dstep_u[:2 * n], "Psi_x": dstep_x[2 * n:], "Psi_u": dstep_u[2 * n:],
            "tau_cmd": tau, "f_meas": f_meas, "x_next": y0[:2 * n], "bf_next": y0[2 * n:]}


@functools.lru_cache(maxsize=None)
def _casadi_part_functions(kind: str, n_sub: int, arm: str = "paper3r"):
    plant = plant_system(arm)
    n, F = plant.n, plant.functions()
    law = controller_function(kind, arm)
    x, tau, q, h = ca.SX.sym("x", 2 * n), ca.SX.sym("tau", n), ca.SX.sym("q", plant.nq), ca.SX.sym("h")
    xn = x
    for _ in range(n_sub):
        xn = F["rk4"](xn, tau, q, h)
    bfn = F["outputs"].call({"x": xn, "tau": tau, "q": q})["base_force"]
    yn = ca.vertcat(xn, bfn)
    step = ca.Function("step_parts", [x, tau, q, h], [yn, ca.jacobian(yn, x), ca.jacobian(yn, tau)])
    meas = F["outputs"].call({"x": x, "tau": ca.SX.zeros(n), "q": q})
    ym = ca.vertcat(x, meas["f_normal"])
    mfun = ca.Function("meas_parts", [x, q], [ym, ca.jacobian(ym, x)])
    ins = Controller(plant.arm, kind).symbols()
    u = ca.vertcat(*ins[:8])
    tau_expr = law(*ins)[0]
    cfun = ca.Function("ctrl_parts", ins, [tau_expr, ca.jacobian(tau_expr, u)])
    return step, mfun, cfun


def casadi_parts(scenario: Scenario, z, r, delay: bool | None = None) -> dict:
    """The same pieces as ``fmu_parts``, from the CasADi functions (exact AD)."""
    st = loop_structure(scenario, delay)
    n = st.n
    z = np.asarray(z, float)
    x = z[:2 * n]
    sl_bf, sl_u = st.slices()
    bf = z[sl_bf] if st.fb_delayed else np.zeros(2)
    n_sub, h = substeps(scenario.sampling_period, scenario.substep)
    step, mfun, cfun = _casadi_part_functions(scenario.controller, n_sub, scenario.arm)
    q = np.asarray(scenario.q)
    ym, dm = (np.array(v) for v in mfun(x, q))
    f_meas = float(ym[2 * n, 0])
    tau, dc = (np.array(v) for v in cfun(x[:n], x[n:], f_meas, *np.asarray(r, float), bf, np.asarray(scenario.c),
                                          np.asarray(scenario.p)))
    tau = tau.ravel()
    applied = z[sl_u] if st.delay else tau
    y0, dx, du = (np.array(v) for v in step(x, applied, q, h))
    return {"structure": st, "C_theta": dc[:, :n], "C_theta_dot": dc[:, n:2 * n], "C_f": dc[:, 2 * n:2 * n + 1],
            "C_r": dc[:, 2 * n + 1:2 * n + 5], "C_bf": dc[:, 2 * n + 5:], "meas_x": dm,
            "Phi_x": dx[:2 * n], "Phi_u": du[:2 * n], "Psi_x": dx[2 * n:], "Psi_u": du[2 * n:],
            "tau_cmd": tau, "f_meas": f_meas, "x_next": y0[:2 * n, 0], "bf_next": y0[2 * n:, 0]}


def assemble(parts: dict) -> tuple[np.ndarray, np.ndarray]:
    """A = dz_{k+1}/dz_k, B = dz_{k+1}/dr_k of the loop from the pieces (either source)."""
    st: LoopStructure = parts["structure"]
    n, nz = st.n, st.nz
    sl_bf, sl_u = st.slices()
    f_x = parts["meas_x"][2 * n:2 * n + 1, :]                       # d f_normal / dx
    Cx = np.hstack([parts["C_theta"], parts["C_theta_dot"]]) @ parts["meas_x"][:2 * n, :] + parts["C_f"] @ f_x
    dtau_dz = np.zeros((n, nz))
    dtau_dz[:, :2 * n] = Cx
    if st.fb_delayed:
        dtau_dz[:, sl_bf] = parts["C_bf"]
    dtau_dr = parts["C_r"]
    if st.delay:
        du_dz = np.zeros((n, nz))
        du_dz[:, sl_u] = np.eye(n)
        du_dr = np.zeros((n, 4))
    else:
        du_dz, du_dr = dtau_dz, dtau_dr
    A = np.zeros((nz, nz))
    B = np.zeros((nz, 4))
    Ex = np.zeros((2 * n, nz))
    Ex[:, :2 * n] = np.eye(2 * n)
    A[:2 * n] = parts["Phi_x"] @ Ex + parts["Phi_u"] @ du_dz
    B[:2 * n] = parts["Phi_u"] @ du_dr
    if st.fb_delayed:
        A[sl_bf] = parts["Psi_x"] @ Ex + parts["Psi_u"] @ du_dz
        B[sl_bf] = parts["Psi_u"] @ du_dr
    if st.delay:
        A[sl_u] = dtau_dz
        B[sl_u] = dtau_dr
    return A, B


def fmu_linearize(scenario: Scenario, z, r, fmus: dict, delay: bool | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(A, B) of the loop entirely from the FMUs (exact controller / measurement parts, differenced plant step)."""
    return assemble(fmu_parts(scenario, z, r, fmus, delay))
