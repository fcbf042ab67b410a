"""The flexible-base study's FMUs (issue 13) as FmuSpec data: the plant on the flexible base and the two laws.

* ``rnsfmu_flex_plant``: ``plant.flexbase.FlexBasePlant`` (internal RK4, substeps of at most ``substep``);
  the outputs of ``rnsfmu_plant`` (``ee_*`` the EE in the world frame, ``base_force_*`` the force of the base
  on link 1 under the torque of the last step, ``kinetic_energy`` the whole system's) and ``base_x/_z``,
  ``base_v_x/_z``, ``spring_force_x/_z`` (the springs' and dampers' force on the base: the measured F_B),
  ``base_energy``. The base starts at rest at its springs' rest position. Model Exchange as the planar
  plant's (flex_plant_model_exchange): x_c = [p_B; theta; V_B; theta_dot] (the outputs ``base_*``,
  ``theta[k]``, ``base_v_*``, ``theta_dot[k]``), d x_c/dt = the ODE the RK4 step integrates, the torque
  held for ``base_force_*`` a discrete state updated at events.
* ``rnsfmu_rns_flex_controller``, ``rnsfmu_os_flex_controller``: ``controller.flex.FlexController``, the
  inputs of ``rnsfmu_<kind>_controller`` and ``base_x/_z``, ``base_v_x/_z`` (measured base position,
  velocity); ``base_force_*`` is the measured force of the world on the base (connect ``spring_force_*``).
  Model Exchange as the planar controllers: an algebraic block, no states.
The reference generator is the planar study's ``rnsfmu_trajectory``. Only arranging, no math here.
"""
from __future__ import annotations

from pathlib import Path

import casadi as ca

from ..controller.flex import FlexController
from ..plant import paper_arm
from ..plant.flexbase import FlexBasePlant
from .models import (CONTROLLER_TUNABLE, algebraic_functions, build_specs, joint_vars, law_parameters,
                     measured_inputs, param_vars, planar_law_outputs, plane_vars, reference_vars, start_pose,
                     state_parameters, trajectory_spec)
from .codegen import SpecError
from .spec import FmuSpec, Variable

FLEX_TUNABLE = CONTROLLER_TUNABLE + ("base_model", "k_bd", "base_damping_target", "bd_mode")
PLANT_ID = "rnsfmu_flex_plant"


def controller_id(kind: str) -> str:
    return f"rnsfmu_{kind}_flex_controller"


def flex_plant_model_exchange(plant: FlexBasePlant, n_params: int) -> dict:
    """The Model Exchange part of the flexible-base plant spec (FmuSpec fields), as models.plant_model_exchange
    for the fixed base: x = [p_B; theta; V_B; theta_dot; tau_held], x_c = x[:nx] with d x_c/dt = ode(x_c, tau, q)
    under the torque input as it is now; tau_held is the discrete state (fmi2NewDiscreteStates: tau_held = tau),
    the torque of the last step in co-simulation."""
    n, nb, nx, nq = plant.n, plant.nb, plant.nx, plant.nq
    axes = ["xyz"[a] for a in plant.desc.plane]
    ode = plant.functions()["ode"]
    x, u, p, t = ca.SX.sym("x", nx + n), ca.SX.sym("u", n), ca.SX.sym("p", n_params), ca.SX.sym("t")
    derivatives = ca.Function("flex_plant_derivatives", [x, u, p, t], [ode(x[:nx], u, p[:nq])],
                              ["x", "u", "p", "t"], ["xdot"])
    event_update = ca.Function("flex_plant_event_update", [x, u, p, t], [ca.vertcat(x[:nx], u)],
                               ["x", "u", "p", "t"], ["x_next"])
    names = (tuple(f"base_{a}" for a in axes) + tuple(f"theta[{k}]" for k in range(1, n + 1))
             + tuple(f"base_v_{a}" for a in axes) + tuple(f"theta_dot[{k}]" for k in range(1, n + 1)))
    if len(names) != nx or len(axes) != nb:
        raise SpecError(f"flexible-base plant: {len(names)} state names for {nx} continuous states")
    return {"model_exchange": True, "derivatives": derivatives, "event_update": event_update,
            "state_variables": names}


def flex_plant_spec(plant: FlexBasePlant | None = None, model_identifier=PLANT_ID) -> FmuSpec:
    plant = plant or FlexBasePlant(paper_arm())
    n, nb, axes = plant.n, plant.nb, ["xyz"[a] for a in plant.desc.plane]
    f = plant.functions()
    q0 = start_pose(plant.desc)
    params = param_vars(plant.params) + state_parameters(n, q0)
    inputs = joint_vars("tau", n, "joint torque", "N.m")
    outputs = (joint_vars("theta", n, "joint angle", "rad") + joint_vars("theta_dot", n, "joint velocity", "rad/s")
               + plane_vars("ee", axes, "EE position (world frame)", "m")
               + plane_vars("ee_v", axes, "EE velocity (world frame)", "m/s")
               + [Variable("f_normal", 0.0, "N", "normal contact force (K delta + D delta_dot)")]
               + plane_vars("f_contact", axes, "contact force on the EE", "N")
               + plane_vars("base_force", axes, "force of the base on link 1 under the torque of the last step", "N")
               + [Variable("kinetic_energy", 0.0, "J", "kinetic energy of the arm and the base"),
                  Variable("penetration", 0.0, "m", "penetration delta of the EE into the surface")]
               + plane_vars("base", axes, "base displacement from its springs' rest position", "m")
               + plane_vars("base_v", axes, "base velocity", "m/s")
               + plane_vars("spring_force", axes, "force of the springs and dampers on the base (F_B)", "N")
               + [Variable("base_energy", 0.0, "J", "1/2 m_b |V_B|^2 + 1/2 K_b |p_B|^2")])
    nq, nx = plant.nq, plant.nx
    x = ca.SX.sym("x", nx + n)          # [p_B; theta; V_B; theta_dot; tau held over the last step]
    u = ca.SX.sym("u", n)
    p = ca.SX.sym("p", len(params))
    t, h = ca.SX.sym("t"), ca.SX.sym("h")
    q = p[:nq]
    theta0, theta_dot0 = p[nq:nq + n], p[nq + n:nq + 2 * n]
    init = ca.Function("flex_plant_init", [p], [ca.vertcat(ca.DM.zeros(nb), theta0, ca.DM.zeros(nb), theta_dot0,
                                                           ca.DM.zeros(n))], ["p"], ["x0"])
    step = ca.Function("flex_plant_step", [x, u, p, t, h], [ca.vertcat(f["rk4"](x[:nx], u, q, h), u)],
                       ["x", "u", "p", "t", "h"], ["x_next"])
    y = f["outputs"](x[:nx], x[nx:], q)
    output = ca.Function("flex_plant_output", [x, u, p, t], [ca.vertcat(*y)], ["x", "u", "p", "t"], ["y"])
    return FmuSpec(model_identifier, "Planar 3R arm on a flexible base (translating in the plane, springs and "
                   "dampers to the world) in contact with a circular surface fixed to the world, fixed-step RK4",
                   params, inputs, outputs, nx + n, init, step, output, substep_parameter="substep",
                   **flex_plant_model_exchange(plant, len(params)))


def flex_controller_spec(kind: str, plant: FlexBasePlant | None = None) -> FmuSpec:
    plant = plant or FlexBasePlant(paper_arm())
    ctrl = FlexController(plant.arm, kind, surface=plant.surface_model())
    law = ctrl.function()
    n, axes = plant.n, ["xyz"[a] for a in plant.desc.plane]
    params = law_parameters(ctrl, FLEX_TUNABLE)
    q0 = start_pose(plant.desc)
    inputs = (measured_inputs(n, q0) + reference_vars()
              + plane_vars("base_force", axes, "measured force of the world on the base (F_B; base_model = 1) or "
                            "of the base on link 1 (base_model = 0, fb_mode = 1)", "N")
              + plane_vars("base", axes, "measured base displacement", "m")
              + plane_vars("base_v", axes, "measured base velocity", "m/s"))
    outputs = (planar_law_outputs(n)
               + [Variable("damping_active", 0.0, "1", "1 when a damped (singularity-robust) inverse acts"),
                  Variable("damping_factor", 0.0, "1", "1 - (s / damping.threshold)^2 of the most damped inverse")]
               + plane_vars("F_B", axes, "base force used by the law (zero for OS-C)", "N"))
    nc = len(ctrl.params)
    u, p, t = ca.SX.sym("u", len(inputs)), ca.SX.sym("p", len(params)), ca.SX.sym("t")
    i = 2 * n
    args = [u[:n], u[n:i], u[i], u[i + 1], u[i + 2], u[i + 3], u[i + 4], u[i + 5:i + 7], u[i + 7:i + 9],
            u[i + 9:i + 11], p[:nc], p[nc:]]
    y = ca.vertcat(*law(*args))
    name = controller_id(kind)
    init, step, output = algebraic_functions(f"{kind}_flex", u, p, t, y)
    title = {"rns": "RNS-C on a flexible base: measured F_B and base velocity, floating-base model (issue 13)",
             "os": "OS-C on a flexible base: fixed-base model (base_model = 0) or floating-base model (1)"}[kind]
    return FmuSpec(name, title, params, inputs, outputs, 0, init, step, output, model_exchange=True)


def flex_specs() -> list[FmuSpec]:
    """The four FMUs of the flexible-base study."""
    plant = FlexBasePlant(paper_arm())
    return [flex_plant_spec(plant), flex_controller_spec("rns", plant), flex_controller_spec("os", plant),
            trajectory_spec()]


def build_flex(out_dir, progress=None) -> dict[str, Path]:
    return build_specs(flex_specs(), out_dir, progress)
