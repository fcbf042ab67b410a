"""The project's FMUs as :class:`FmuSpec` data: plant, RNS-C, OS-C and the trajectory.

Each spec only arranges the CasADi functions of ``plant/`` and ``controller/`` into the
(x, u, p, t) form of the shared wrapper and names every scalar variable; no math here.
Vector quantities become scalar FMI variables: joint vectors ``theta[1]`` .. ``theta[n]``,
plane vectors ``ee_x``, ``ee_z`` (the arm plane's axes).
"""
from __future__ import annotations

from pathlib import Path

import casadi as ca
import numpy as np

from ..controller import Controller
from ..controller.trajectory import build_trajectory, trajectory_parameters
from ..plant import PlantSystem, paper_arm
from ..plant.parameters import Parameter
from .builder import SCALAR_SUFFIX, build_fmu
from .docs import icon_data
from .spec import FmuSpec, Variable

MIN_SUBSTEP = 1e-7     # s: below it one 1 ms step would take > 1e4 substeps of no use

DESCRIPTIONS = {
    "theta": ("rad", "joint angle (relative)"),
    "theta_dot": ("rad/s", "joint velocity"),
    "tau": ("N.m", "joint torque"),
}


def param_vars(params: list[Parameter], tunable=()) -> list[Variable]:
    return [Variable(p.name, float(p.value), p.unit, p.description, p.type,
                     "tunable" if p.name in tunable else "fixed", p.min, p.max) for p in params]


def joint_vars(name, n, description, unit, start=0.0, variability="continuous"):
    return [Variable(f"{name}[{k}]", start, unit, f"{description}, joint {k}", "Real", variability)
            for k in range(1, n + 1)]


def plane_vars(name, axes, description, unit, start=0.0):
    return [Variable(f"{name}_{a}", start, unit, f"{description}, world {a}") for a in axes]


def start_pose(desc) -> np.ndarray:
    """The arm's initial configuration q0 of its description (zeros when it gives none)."""
    return desc.q0 if desc.q0 is not None else np.zeros(desc.n)


def law_parameters(ctrl, tunable) -> list[Variable]:
    """A controller FMU's parameters: the law's (those named in ``tunable`` tunable), then its arm model's."""
    return param_vars(ctrl.params, tunable) + param_vars(ctrl.arm.layout.parameters)


def measured_inputs(n: int, q0) -> list[Variable]:
    """A controller's measured inputs theta[k] (start values: the arm's initial configuration q0, away from the
    straight-arm singularity), theta_dot[k] and f_meas."""
    return ([Variable(f"theta[{k}]", float(q0[k - 1]), "rad", f"measured joint angle, joint {k}")
             for k in range(1, n + 1)]
            + joint_vars("theta_dot", n, "measured joint velocity", "rad/s")
            + [Variable("f_meas", 0.0, "N", "measured normal contact force")])


def reference_vars() -> list[Variable]:
    """x_des, v_des, a_des, f_des: the planar reference (the trajectory's outputs, the controllers' inputs)."""
    return [Variable("x_des", 0.0, "m", "desired arc length along the surface from the start point"),
            Variable("v_des", 0.0, "m/s", "desired tangential velocity"),
            Variable("a_des", 0.0, "m/s2", "desired tangential acceleration"),
            Variable("f_des", 0.0, "N", "desired normal contact force")]


def planar_law_outputs(n: int) -> list[Variable]:
    """The planar laws' outputs tau[k], cond_mobility, cond_coupling, kinetic_energy, x, v, force_error (the
    damping and F_B outputs follow, described by each spec)."""
    return (joint_vars("tau", n, "joint torque command", "N.m")
            + [Variable("cond_mobility", 1.0, "1", "condition number of the mobility tensor J M^-1 J^T"),
               Variable("cond_coupling", 1.0, "1", "condition number of M_Al M_Al^T"),
               Variable("kinetic_energy", 0.0, "J", "kinetic energy of the arm (model)"),
               Variable("x", 0.0, "m", "measured arc length along the surface"),
               Variable("v", 0.0, "m/s", "measured tangential velocity"),
               Variable("force_error", 0.0, "N", "f_des - f_meas")])


def algebraic_functions(prefix: str, u, p, t, y) -> tuple[ca.Function, ca.Function, ca.Function]:
    """init, step, output (CasADi names ``<prefix>_init``, ``_step``, ``_output``) of an FMU without states whose
    outputs are ``y(u, p, t)`` (controllers, references)."""
    x, h = ca.SX.sym("x", 0), ca.SX.sym("h")
    init = ca.Function(f"{prefix}_init", [p], [ca.DM.zeros(0)], ["p"], ["x0"])
    step = ca.Function(f"{prefix}_step", [x, u, p, t, h], [x], ["x", "u", "p", "t", "h"], ["x_next"])
    output = ca.Function(f"{prefix}_output", [x, u, p, t], [y], ["x", "u", "p", "t"], ["y"])
    return init, step, output


def state_parameters(n: int, q0) -> list[Variable]:
    """The plant FMU's initial state and integrator parameters (after the model's): theta0, theta_dot0, substep."""
    params = [Variable(f"theta0[{k}]", float(q0[k - 1]), "rad", f"initial joint angle, joint {k}",
                       variability="fixed") for k in range(1, n + 1)]
    params += [Variable(f"theta_dot0[{k}]", 0.0, "rad/s", f"initial joint velocity, joint {k}", variability="fixed")
               for k in range(1, n + 1)]
    params += [Variable("substep", 1.0e-4, "s", "largest RK4 substep of the internal integrator",
                        variability="fixed", min=MIN_SUBSTEP)]
    return params


def plant_init(n: int, nq: int, n_params: int) -> ca.Function:
    """x0 = [theta0; theta_dot0; 0] from p = [model (nq); theta0; theta_dot0; substep] (the torque held is 0)."""
    p = ca.SX.sym("p", n_params)
    return ca.Function("plant_init", [p], [ca.vertcat(p[nq:nq + 2 * n], ca.DM.zeros(n))], ["p"], ["x0"])


def plant_model_exchange(n: int, nq: int, n_params: int, ode: ca.Function) -> dict:
    """The Model Exchange part of a plant spec (FmuSpec fields).

    x = [theta; theta_dot; tau_held]: x_c = [theta; theta_dot] (the outputs theta[k], theta_dot[k]) with
    d x_c/dt = ode(x_c, tau, q), the forward dynamics the RK4 step integrates, under the torque input as it is
    now; tau_held is a discrete state, the torque at the last event (fmi2NewDiscreteStates: tau_held = tau), for
    the outputs of "the torque of the last step" (base_force_*), as in co-simulation, where it is the torque
    of the last doStep. So no output depends on the torque input directly, in either interface."""
    x, u, p, t = ca.SX.sym("x", 3 * n), ca.SX.sym("u", n), ca.SX.sym("p", n_params), ca.SX.sym("t")
    q = p[:nq]
    derivatives = ca.Function("plant_derivatives", [x, u, p, t], [ode(x[:2 * n], u, q)], ["x", "u", "p", "t"],
                              ["xdot"])
    event_update = ca.Function("plant_event_update", [x, u, p, t], [ca.vertcat(x[:2 * n], u)],
                               ["x", "u", "p", "t"], ["x_next"])
    names = tuple(f"theta[{k}]" for k in range(1, n + 1)) + tuple(f"theta_dot[{k}]" for k in range(1, n + 1))
    return {"model_exchange": True, "derivatives": derivatives, "event_update": event_update,
            "state_variables": names}


def plant_spec(plant: PlantSystem | None = None, model_identifier="rnsfmu_plant") -> FmuSpec:
    """The arm in contact with the surface; internal RK4 with substeps of at most ``substep``."""
    plant = plant or PlantSystem(paper_arm())
    n, axes = plant.n, ["xyz"[a] for a in plant.desc.plane]
    f = plant.functions()
    q0 = start_pose(plant.desc)
    params = param_vars(plant.params) + state_parameters(n, q0)
    inputs = joint_vars("tau", n, "joint torque", "N.m")
    outputs = (joint_vars("theta", n, "joint angle", "rad") + joint_vars("theta_dot", n, "joint velocity", "rad/s")
               + plane_vars("ee", axes, "EE position", "m") + plane_vars("ee_v", axes, "EE velocity", "m/s")
               + [Variable("f_normal", 0.0, "N", "normal contact force (K delta + D delta_dot)")]
               + plane_vars("f_contact", axes, "contact force on the EE", "N")
               + plane_vars("base_force", axes, "force of the base on link 1 under the torque of the last step", "N")
               + [Variable("kinetic_energy", 0.0, "J", "kinetic energy of the arm"),
                  Variable("penetration", 0.0, "m", "penetration delta of the EE into the surface")])
    nq = plant.nq
    x = ca.SX.sym("x", 3 * n)          # [theta; theta_dot; tau held over the last step]
    u = ca.SX.sym("u", n)
    p = ca.SX.sym("p", len(params))
    t, h = ca.SX.sym("t"), ca.SX.sym("h")
    q = p[:nq]
    init = plant_init(n, nq, len(params))
    step = ca.Function("plant_step", [x, u, p, t, h], [ca.vertcat(f["rk4"](x[:2 * n], u, q, h), u)],
                       ["x", "u", "p", "t", "h"], ["x_next"])
    y = f["outputs"](x[:2 * n], x[2 * n:], q)
    output = ca.Function("plant_output", [x, u, p, t], [ca.vertcat(*y)], ["x", "u", "p", "t"], ["y"])
    return FmuSpec(model_identifier, "Planar 3R arm in contact with a circular surface (bilateral or unilateral "
                   "spring/damper along the normal), fixed-step RK4", params, inputs, outputs, 3 * n,
                   init, step, output, substep_parameter="substep",
                   extra={"icon": icon_data("plant", plant.desc)},
                   **plant_model_exchange(n, nq, len(params), f["ode"]))


CONTROLLER_TUNABLE = ("kp", "kd", "kf", "k_null", "k_rl", "fb_mode", "printed_33", "dyn_consistent",
                      "damping.threshold", "damping.max", "kp_posture")


def controller_spec(kind: str, plant: PlantSystem | None = None, model_identifier=None) -> FmuSpec:
    """RNS-C or OS-C: torque as a direct-feedthrough function of the inputs at the same time."""
    plant = plant or PlantSystem(paper_arm())
    ctrl = Controller(plant.arm, kind, surface=plant.surface_model())
    law = ctrl.function()
    n, axes = plant.n, ["xyz"[a] for a in plant.desc.plane]
    params = law_parameters(ctrl, CONTROLLER_TUNABLE)
    q0 = start_pose(plant.desc)
    inputs = (measured_inputs(n, q0) + reference_vars()
              + plane_vars("base_force", axes, "measured force of the base on link 1 (for the delayed F_B)", "N"))
    outputs = (planar_law_outputs(n)
               + [Variable("damping_active", 0.0, "1", "1 when a damped (singularity-robust) inverse acts, "
                           "i.e. an inverted 2x2 matrix has eigenvalue ratio < damping.threshold; else 0"),
                  Variable("damping_factor", 0.0, "1", "1 - (s / damping.threshold)^2 of the most damped "
                           "inverse (s its eigenvalue ratio): 0 undamped .. 1 singular")]
               + plane_vars("F_B", axes, "base constraint force used by the law (zero for OS-C)", "N"))
    nc = len(ctrl.params)
    u, p, t = ca.SX.sym("u", len(inputs)), ca.SX.sym("p", len(params)), ca.SX.sym("t")
    args = [u[:n], u[n:2 * n], u[2 * n], u[2 * n + 1], u[2 * n + 2], u[2 * n + 3], u[2 * n + 4], u[2 * n + 5:],
            p[:nc], p[nc:]]
    y = ca.vertcat(*law(*args))
    name = model_identifier or f"rnsfmu_{kind}_controller"
    init, step, output = algebraic_functions(kind, u, p, t, y)
    title = {"rns": "Reaction null-space motion/force controller RNS-C (Nenchev, Okawa, Sone 2015, (32)-(33))",
             "os": "Operational-space motion/force controller OS-C ((5)-(6))"}[kind]
    # Model Exchange: an algebraic block (no states; the outputs are functions of the inputs)
    # fb_mode stays an Integer (0..2, meanings in its description), not an FMI Enumeration: libcosim ignores an
    # ssv:Integer value bound to an Enumeration variable and aborts on ssv:Enumeration (docs/importers/README.md)
    return FmuSpec(name, title, params, inputs, outputs, 0, init, step, output, model_exchange=True,
                   extra={"icon": icon_data(kind, plant.desc)})


def trajectory_spec(n_waypoints: int = 3, model_identifier="rnsfmu_trajectory") -> FmuSpec:
    """The reference generator: outputs x_des, v_des, a_des, f_des as functions of time."""
    traj = build_trajectory(n_waypoints)
    params = param_vars(trajectory_parameters(n_waypoints))
    outputs = reference_vars()
    u, p, t = ca.SX.sym("u", 0), ca.SX.sym("p", len(params)), ca.SX.sym("t")
    init, step, output = algebraic_functions("traj", u, p, t, ca.vertcat(*traj(t, p)))
    return FmuSpec(model_identifier, f"Reference of the studies: quintic arc-angle splines through {n_waypoints} "
                   "waypoints and a quintic force ramp", params, [], outputs, 0, init, step, output,
                   model_exchange=True, extra={"icon": icon_data("trajectory")})


def all_specs() -> list[FmuSpec]:
    """Every FMU of the project, for the paper's arm."""
    plant = PlantSystem(paper_arm())
    return [plant_spec(plant), controller_spec("rns", plant), controller_spec("os", plant), trajectory_spec()]


def build_specs(specs: list[FmuSpec], out_dir, progress=None, fmi_version: int = 2,
                scalar: bool = False) -> dict[str, Path]:
    """Build ``specs`` into ``out_dir`` (skipping those whose inputs did not change): model identifier of the spec
    -> .fmu; ``progress(model identifier of the FMU)`` before each one. ``fmi_version``, ``scalar``: as
    builder.build_fmu takes them (FMI 3.0: give it its own folder)."""
    out = {}
    for spec in specs:
        if progress:
            progress(spec.model_identifier + (SCALAR_SUFFIX if scalar else ""))
        out[spec.model_identifier] = build_fmu(spec, out_dir, fmi_version=fmi_version, scalar=scalar)
    return out


def build_all(out_dir, progress=None, fmi_version: int = 2, scalar: bool = False) -> dict[str, Path]:
    """Build every FMU into ``out_dir`` (skipping those whose inputs did not change); FMI 3.0 as build_specs."""
    return build_specs(all_specs(), out_dir, progress, fmi_version, scalar)
