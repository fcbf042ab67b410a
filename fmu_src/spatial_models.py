"""The FMUs of a spatial arm (any serial chain of a URDF) as :class:`FmuSpec` data.

For one arm description: the plant (the arm with its TCP on a plane, ``plant/table.py``), RNS-C and
OS-C with the 6-D pose task and the force loop along the normal (``controller/spatial_task.py``),
and one arm-independent path generator (``controller/path.py``). Same shared wrapper and builder
as the planar FMUs (:mod:`rnsfmu.fmu.models`); no math here, only the arrangement into the
wrapper's (x, u, p, t) form and the names.

FMI names (what other tools wire to): plant inputs ``tau[k]``; outputs ``theta[k]``, ``theta_dot[k]``,
``f_normal``, ``ee_x``/``ee_y``/``ee_z`` (TCP position) ...; parameters ``theta0[k]``, ``theta_dot0[k]``,
``surface.stiffness``, ``surface.damping`` ...; controller inputs ``theta[k]``, ``theta_dot[k]``,
``f_meas``, the references ``p_des_*``, ``v_des_*``, ``a_des_*``, ``f_des`` and the plant's base wrench
``base_force_*``, ``base_moment_*``; output ``tau[k]``.
"""
from __future__ import annotations

from pathlib import Path

import casadi as ca

from ..controller.path import N_SEGMENTS, OUTPUTS as PATH_OUTPUTS, build_path, path_parameters
from ..controller.spatial_task import INTEGRAL_NAMES, NZ, SpatialTaskController
from ..plant.description import ArmDescription
from ..plant.table import TablePlant
from .models import (algebraic_functions, build_specs, joint_vars, law_parameters, measured_inputs, param_vars,
                     start_pose, state_parameters)
from .docs import icon_data
from .spec import FmuSpec, Variable

XYZ = "xyz"
CONTROLLER_TUNABLE = ("kp", "kd", "kf", "kp_rot", "kd_rot", "k_null", "k_rl", "fb_mode", "dyn_consistent",
                      "saturate", "orient.roll", "orient.pitch", "orient.yaw", "damping.threshold", "damping.max",
                      "kp_posture", "gravity_joint_space", "ki", "ki_rot", "ki_f", "integral.position_max",
                      "integral.orientation_max", "integral.force_max")


def _xyz(name, description, unit, start=0.0):
    return [Variable(f"{name}_{a}", start, unit, f"{description}, world {a}") for a in XYZ]


def arm_summary(desc: ArmDescription) -> str:
    joints = ", ".join(j.name for j in desc.joints)
    return f"arm {desc.name!r}, {desc.n} revolute joints ({joints})"


def identifiers(name: str) -> dict[str, str]:
    """component -> model identifier of the FMUs of arm ``name``."""
    return {"plant": f"rnsfmu_{name}_plant", "rns": f"rnsfmu_{name}_rns_controller",
            "os": f"rnsfmu_{name}_os_controller", "path": "rnsfmu_path"}


def table_plant_spec(plant: TablePlant, model_identifier: str) -> FmuSpec:
    """The arm with point contact of its TCP on a plane; internal RK4 with substeps of at most ``substep``."""
    n, desc = plant.n, plant.desc
    f = plant.functions()
    q0 = start_pose(desc)
    params = param_vars(plant.params) + state_parameters(n, q0)
    inputs = joint_vars("tau", n, "joint torque", "N.m")
    outputs = (joint_vars("theta", n, "joint angle", "rad") + joint_vars("theta_dot", n, "joint velocity", "rad/s")
               + _xyz("ee", "TCP position", "m") + _xyz("ee_v", "TCP velocity", "m/s")
               + [Variable("f_normal", 0.0, "N", "normal contact force K delta + D delta_dot")]
               + _xyz("f_contact", "contact force on the TCP (normal and friction)", "N")
               + _xyz("base_force", "force of the base on link 1 under the torque of the last step", "N")
               + _xyz("base_moment", "moment (about the world origin) of the base on link 1", "N.m")
               + [Variable("kinetic_energy", 0.0, "J", "kinetic energy of the arm"),
                  Variable("penetration", 0.0, "m", "penetration delta of the TCP into the plane")]
               + joint_vars("tau_motor", n, "motor torque tau + g_FCI after saturation, last step", "N.m")
               + joint_vars("tau_friction", n, "joint friction torque (subtracted from the motor torque)", "N.m")
               + joint_vars("joint_stop_active", n, "1 when the joint is past a URDF limit (in its stop)", "1")
               + [Variable("limit_contact", 0.0, "1", "number of joints past a URDF limit (in their stops)"),
                  Variable("torque_saturated", 0.0, "1", "1 when some |tau + g_FCI| of the last step exceeds its "
                           "URDF effort (clipped if torque_saturation.on)"),
                  Variable("velocity_limit", 0.0, "1", "1 when some |theta_dot| exceeds its URDF velocity limit")])
    nq, nr = plant.nq, plant.n_loop
    nx = 3 * n + nr
    # x = [theta; theta_dot; tau held over the last step; r], r = [g_held; t_next; sampled] the robot loop's held
    # FCI compensation (plant.table: TablePlant._robot_loop_functions)
    ps = ca.SX.sym("p", len(params))
    init = ca.Function("plant_init", [ps], [ca.vertcat(ps[nq:nq + 2 * n], ca.DM.zeros(n),
                                                       f["loop_init"](ps[nq:nq + n], ps[:nq]))], ["p"], ["x0"])
    # the step stays an MX graph: it calls the plant's compact rk4/ODE Functions instead of inlining them
    xm, um, pm = ca.MX.sym("x", nx), ca.MX.sym("u", n), ca.MX.sym("p", len(params))
    tm, hm = ca.MX.sym("t"), ca.MX.sym("h")
    xr = f["substep"](ca.vertcat(xm[:2 * n], xm[3 * n:]), um, pm[:nq], tm, hm)
    step = ca.Function("plant_step", [xm, um, pm, tm, hm], [ca.vertcat(xr[:2 * n], um, xr[2 * n:])],
                       ["x", "u", "p", "t", "h"], ["x_next"])
    x, u, p, t = ca.SX.sym("x", nx), ca.SX.sym("u", n), ca.SX.sym("p", len(params)), ca.SX.sym("t")
    tau_robot, q_robot = f["loop_torque"](x[3 * n:], x[2 * n:3 * n], p[:nq])     # = f["loop_outputs"], as SX
    y = f["outputs"](x[:2 * n], tau_robot, q_robot)
    output = ca.Function("plant_output", [x, u, p, t], [ca.vertcat(*y)], ["x", "u", "p", "t"], ["y"])
    return FmuSpec(model_identifier, f"Spatial arm with its tool centre point in contact with a plane (bilateral or "
                   f"unilateral spring/damper along the normal, optional viscous-Coulomb friction), gravity, fixed-step "
                   f"RK4; options: FCI gravity compensation, torque saturation, joint friction, joint stops, payload; "
                   f"{arm_summary(desc)}", params, inputs, outputs, nx, init, step, output,
                   substep_parameter="substep", extra={"arm": desc.name, "icon": icon_data("plant", desc)},
                   **_table_plant_model_exchange(n, nq, nx, len(params), f["ode"]))


def _table_plant_model_exchange(n: int, nq: int, nx: int, n_params: int, ode: ca.Function) -> dict:
    """The Model Exchange part of the spatial plant (FmuSpec fields): x_c = [theta; theta_dot] with d x_c/dt =
    ode(x_c, tau, q), the forward dynamics under the torque input as it is now; x_d = [tau_held; r] with
    fmi2NewDiscreteStates setting tau_held = tau (the torque of the last step, as in co-simulation) and keeping r.
    The wrapper has no time events, so Model Exchange has no ticks of the robot's loop: r is never sampled and the
    FCI compensation is the continuous g(q(t)) (``fci_gravity.period`` = 0) whatever the period."""
    x, u, p, t = ca.SX.sym("x", nx), ca.SX.sym("u", n), ca.SX.sym("p", n_params), ca.SX.sym("t")
    derivatives = ca.Function("plant_derivatives", [x, u, p, t], [ode(x[:2 * n], u, p[:nq])], ["x", "u", "p", "t"],
                              ["xdot"])
    event_update = ca.Function("plant_event_update", [x, u, p, t], [ca.vertcat(x[:2 * n], u, x[3 * n:])],
                               ["x", "u", "p", "t"], ["x_next"])
    names = tuple(f"theta[{k}]" for k in range(1, n + 1)) + tuple(f"theta_dot[{k}]" for k in range(1, n + 1))
    return {"model_exchange": True, "derivatives": derivatives, "event_update": event_update,
            "state_variables": names}


def spatial_controller_spec(desc: ArmDescription, kind: str, model_identifier: str,
                            controller: SpatialTaskController | None = None) -> FmuSpec:
    """RNS-C or OS-C with the 6-D pose task: torque as a direct-feedthrough function of the inputs and of the
    task's integrators z (the FMU's state, ``SpatialTaskController.function(integral=True)``): init z = 0, doStep
    z <- clamp(z + H z_rate(u)) (``integrator_step``), outputs at z; Model Exchange: z continuous, dz/dt of
    ``integrator_rate``. With the integral gains 0 (default) z stays 0."""
    ctrl = controller or SpatialTaskController(desc, kind)
    law = ctrl.function(integral=True)
    n = desc.n
    params = law_parameters(ctrl, CONTROLLER_TUNABLE)
    q0 = start_pose(desc)
    inputs = (measured_inputs(n, q0)
              + _xyz("p_des", "desired TCP position", "m") + _xyz("v_des", "desired TCP velocity", "m/s")
              + _xyz("a_des", "desired TCP acceleration", "m/s2")
              + [Variable("f_des", 0.0, "N", "desired normal contact force")]
              + _xyz("base_force", "measured force of the base on link 1 (for the delayed F_B)", "N")
              + _xyz("base_moment", "measured moment of the base on link 1 about the world origin", "N.m"))
    outputs = (joint_vars("tau", n, "joint torque command", "N.m")
               + [Variable("saturated", 0.0, "1", "1 when a torque command was clipped to tau_max"),
                  Variable("damping_active", 0.0, "1", "1 when the law's inverses are damped (near a singularity)"),
                  Variable("damping_factor", 0.0, "1", "1 - (s / damping.threshold)^2 (0: no damping, 1: singular)"),
                  Variable("cond_mobility", 1.0, "1", "condition number of the 6x6 mobility tensor J M^-1 J^T"),
                  Variable("kinetic_energy", 0.0, "J", "kinetic energy of the arm (model)"),
                  Variable("position_error", 0.0, "m", "|P_t (p_des - p)|: TCP position error in the plane"),
                  Variable("orientation_error", 0.0, "rad", "|e_R|: TCP orientation error (sin of the angle)"),
                  Variable("force_error", 0.0, "N", "f_des - f_meas")]
               + _xyz("F_B_force", "base constraint force used by the law (zero for OS-C)", "N")
               + _xyz("F_B_moment", "base constraint moment used by the law (zero for OS-C)", "N.m")
               + [Variable(name, 0.0, unit, f"state: integral of the {what} (0 while its gain is 0)")
                  for name, unit, what in zip(INTEGRAL_NAMES, ["m.s"] * 3 + ["rad.s"] * 3 + ["N.s"],
                                              [f"in-plane position error, world {a}" for a in XYZ]
                                              + [f"orientation error e_R, world {a}" for a in XYZ]
                                              + ["normal force error"])])
    nc = len(ctrl.params)
    sym = ca.MX if law.is_a("MXFunction") else ca.SX       # RNS-C: an MX graph with conditional branches
    u, p, t = sym.sym("u", len(inputs)), sym.sym("p", len(params)), sym.sym("t")
    x, h = sym.sym("x", NZ), sym.sym("h")
    i = 2 * n
    args = [u[:n], u[n:i], u[i], u[i + 1:i + 4], u[i + 4:i + 7], u[i + 7:i + 10], u[i + 10], u[i + 11:i + 17],
            p[:nc], p[nc:], x]
    outs = law(*args)
    rate = ctrl.rate_function()(*args)       # the integrators' rate alone (the step does not run the law)
    y = ca.vertcat(*outs[:-1], x)
    init = ca.Function(f"{kind}_init", [p], [ca.DM.zeros(NZ)], ["p"], ["x0"])
    step = ca.Function(f"{kind}_step", [x, u, p, t, h], [ctrl.integrator_step()(x, rate, h, p[:nc])],
                       ["x", "u", "p", "t", "h"], ["x_next"])
    output = ca.Function(f"{kind}_output", [x, u, p, t], [y], ["x", "u", "p", "t"], ["y"])
    # tau, saturated, damping_active, damping_factor alone: without cond_mobility's eigenvalues (OS-C computes them
    # only near a singularity then), the kinetic energy, the task errors and F_B, for an importer that reads the
    # torque only (a robot's loop, a Simulink model wired to tau)
    output_fast = ca.Function(f"{kind}_output_fast", [x, u, p, t], [ca.vertcat(*outs[:4])], ["x", "u", "p", "t"],
                              ["y_fast"])
    derivatives = ca.Function(f"{kind}_derivatives", [x, u, p, t], [ctrl.integrator_rate()(x, rate, p[:nc])],
                              ["x", "u", "p", "t"], ["xdot"])
    title = {"rns": "Reaction null-space motion/force controller RNS-C (Nenchev, Okawa, Sone 2015, (32)-(33))",
             "os": "Operational-space motion/force controller OS-C ((5)-(6))"}[kind]
    return FmuSpec(model_identifier, f"{title}, 6-D pose task with force along the plane's normal; "
                   f"{arm_summary(desc)}", params, inputs, outputs, NZ, init, step, output,
                   extra={"arm": desc.name, "icon": icon_data(kind, desc)}, model_exchange=True,
                   derivatives=derivatives, state_variables=tuple(INTEGRAL_NAMES), output_fast=output_fast)


def path_spec(n_segments: int = N_SEGMENTS, model_identifier="rnsfmu_path") -> FmuSpec:
    """The reference of the spatial studies: a path of lines, arcs and pauses in a plane, and a force ramp."""
    path = build_path(n_segments)
    params = param_vars(path_parameters(n_segments))
    outputs = (_xyz("p_des", "desired TCP position", "m") + _xyz("v_des", "desired TCP velocity", "m/s")
               + _xyz("a_des", "desired TCP acceleration", "m/s2")
               + [Variable("f_des", 0.0, "N", "desired normal contact force")])
    assert PATH_OUTPUTS == ["p_des", "v_des", "a_des", "f_des"]
    u, p, t = ca.SX.sym("u", 0), ca.SX.sym("p", len(params)), ca.SX.sym("t")
    init, step, output = algebraic_functions("path", u, p, t, ca.vertcat(*path(t, p)))
    return FmuSpec(model_identifier, f"Reference of the spatial studies: {n_segments} path segments (lines, arcs, "
                   "pauses) in a plane with quintic timing, and a quintic force ramp", params, [], outputs, 0,
                   init, step, output, model_exchange=True, extra={"icon": icon_data("path")})


def arm_specs(desc: ArmDescription, name: str | None = None) -> list[FmuSpec]:
    """The four FMUs of a spatial arm: plant, RNS-C, OS-C, path."""
    ids = identifiers(name or desc.name)
    plant = TablePlant(desc)
    return [table_plant_spec(plant, ids["plant"]), spatial_controller_spec(desc, "rns", ids["rns"]),
            spatial_controller_spec(desc, "os", ids["os"]), path_spec()]


def build_arm(desc: ArmDescription, out_dir, name: str | None = None, progress=None, fmi_version: int = 2,
              scalar: bool = False) -> dict[str, Path]:
    """Build the FMUs of ``desc`` into ``out_dir`` (skipping those whose inputs did not change); FMI 3.0 as
    models.build_specs."""
    return build_specs(arm_specs(desc, name), out_dir, progress, fmi_version, scalar)
