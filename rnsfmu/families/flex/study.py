"""The flexible-base study (issue 13; docs/flexible-base.md): scenarios, reference simulation, figures.

Scenarios ``[scenarios.flex-*]`` of scenarios.toml carry ``family = "flex"``: a planar scenario (resolved by
``scenarios.resolve_tables`` from ``[defaults]``) whose plant is ``plant.flexbase.FlexBasePlant`` (the arm's
``base.mass`` is the base's mass m_b and m0 of the controller's model; ``base.stiffness``, ``base.damping``
the springs and dampers to the world) and whose controller is ``controller.flex.FlexController`` (its
options ``base_model``, ``k_bd``, ``base_damping_target`` after laws.py's parameters). The base starts at
rest at its springs' rest position.

The reference simulation is ``rnsfmu.families.planar.study``'s (same time grid, zero-order hold, delay rule) with the
flexible plant (state [p_B; theta; V_B; theta_dot]) and the controller fed with the plant's spring-damper force
(``base_force``), base position and velocity. Its Table has ``refsim``'s columns (``ee_*`` the world EE,
``base_force_*`` the force of B on link 1) and ``FLEX_COLUMNS``.
"""
from __future__ import annotations

import dataclasses
import functools
import math

import casadi as ca
import numpy as np

from ...controller.flex import FlexController, flex_parameters
from ...controller.trajectory import build_trajectory, trajectory_parameters
from ...metrics import Table, at
from ..planar.study import compute_metrics as planar_metrics, record_columns
from ...plant import paper_arm
from ...plant.description import DescriptionError
from ...plant.flexbase import FlexBasePlant
from ...plant.parameters import check_values
from ..planar.study import hold_and_step, nullspace_function, planar_row, simulate as simulate_fixed
from ...sampling import sample_loop
from ...scenarios import ScenarioError, apply_overrides, load_scenario, number, resolve_tables

FLEX_PLANT_KEYS = ("base.stiffness", "base.damping")
FLEX_COLUMNS = ["base_x", "base_z", "base_v_x", "base_v_z", "spring_force_x", "spring_force_z", "base_energy",
                "f_contact_x", "f_contact_z"]
FLEX_CONTROLLER_FMU = {"rns": "rnsfmu_rns_flex_controller", "os": "rnsfmu_os_flex_controller"}
FLEX_PLANT_FMU = "rnsfmu_flex_plant"


@functools.lru_cache(maxsize=None)
def flex_plant():
    return FlexBasePlant(paper_arm())


@functools.lru_cache(maxsize=None)
def flex_controller(kind: str):
    plant = flex_plant()
    return FlexController(plant.arm, kind, surface=plant.surface_model())


def flex_controller_names(kind: str) -> list[str]:
    return [p.name for p in flex_parameters(kind)]


# ------------------------------------------------------------------ scenarios

def resolve_flex(name: str, raw: dict, overrides: dict):
    """The flex scenario ``name`` from its merged table ``raw`` ([defaults] + its own) and ``overrides``."""
    raw = {k: (dict(v) if isinstance(v, dict) else v) for k, v in raw.items() if k != "family"}
    kind = overrides.get("controller", raw.get("controller", "rns"))
    flex_c = flex_controller_names(kind) if kind in FLEX_CONTROLLER_FMU else []
    plant_extra = {k: raw.get("plant", {}).pop(k) for k in FLEX_PLANT_KEYS if k in raw.get("plant", {})}
    ctrl_extra = {k: raw.get("controller_parameters", {}).pop(k) for k in list(flex_c)
                  if k in raw.get("controller_parameters", {})}
    rest = {}
    for key, value in overrides.items():
        k = key.replace("__", ".")
        bare = k[len("plant."):] if k.startswith("plant.") else k
        cbare = k[len("controller."):] if k.startswith("controller.") else k
        if bare in FLEX_PLANT_KEYS:
            plant_extra[bare] = value
        elif cbare in flex_c:
            ctrl_extra[cbare] = value
        else:
            rest[key] = value
    s = resolve_tables(name, apply_overrides(raw, rest))
    plant = flex_plant()
    base = {p.name: p.value for p in plant.params[-len(FLEX_PLANT_KEYS):]}
    base.update({k: number(v, f"plant parameter {k}") for k, v in plant_extra.items()})
    q = np.concatenate([s.q, [base[k] for k in FLEX_PLANT_KEYS]])
    ctrl = flex_controller(s.controller)
    cv = {p.name: p.value for p in ctrl.params[len(ctrl.fixed_params):]}
    cv.update({k: number(v, f"controller parameter {k}") for k, v in ctrl_extra.items()})
    c = np.concatenate([s.c, [cv[k] for k in flex_controller_names(s.controller)]])
    try:
        check_values(plant.params, q, "plant")
        check_values(ctrl.params, c, f"{s.controller} controller")
    except DescriptionError as exc:
        raise ScenarioError(f"scenario {name!r}: {exc}") from None
    settings = dict(s.settings)
    settings["plant"] = {**settings.get("plant", {}), **plant_extra}
    settings["controller_parameters"] = {**settings.get("controller_parameters", {}), **ctrl_extra}
    ro = _readonly
    return dataclasses.replace(s, family="flex", plant_names=tuple(plant.names), q=ro(q),
                               controller_names=tuple(ctrl.names), c=ro(c), settings=type(s.settings)(settings))


def _readonly(a):
    a = np.array(a, dtype=float)
    a.setflags(write=False)
    return a


def flex_x0(s) -> np.ndarray:
    """[p_B; theta; V_B; theta_dot] at t = 0: the base at rest at its springs' rest position."""
    return np.concatenate([np.zeros(2), s.theta0, np.zeros(2), s.theta_dot0])


# ------------------------------------------------------------------ reference simulation

def flex_columns(n: int = 3) -> list[str]:
    return record_columns(n) + FLEX_COLUMNS


@functools.lru_cache(maxsize=None)
def sample_function(kind: str, n_substeps: int, n_waypoints: int) -> ca.Function:
    """refsim.sample_function for the flexible base: (x, tau_prev, tau_cmd_prev, use_previous, t, q, c, w, h, pm) ->
    (row, x_next, tau, tau_cmd), ``row`` = ``flex_columns`` without t; ``pm`` the controller's arm model (the
    scenario's ``p``: the plant's arm unless ``model.NAME`` overrides it)."""
    plant = flex_plant()
    n, arm = plant.n, plant.arm
    F = plant.functions()
    ctrl = flex_controller(kind).function()
    traj = build_trajectory(n_waypoints)
    null = nullspace_function("paper3r")
    x, tau_prev, tau_cmd_prev = ca.SX.sym("x", plant.nx), ca.SX.sym("tau_prev", n), ca.SX.sym("tau_cmd_prev", n)
    use_prev, t, h = ca.SX.sym("use_previous"), ca.SX.sym("t"), ca.SX.sym("h")
    q, c = ca.SX.sym("q", plant.nq), ca.SX.sym("c", ctrl.size1_in("c"))
    w = ca.SX.sym("w", traj.size1_in("w"))
    p, pm = q[:arm.np], ca.SX.sym("pm", arm.np)
    out = F["outputs"].call({"x": x, "tau": tau_prev, "q": q})
    ref = traj.call({"t": t, "w": w})
    co = ctrl.call({"theta": out["theta"], "theta_dot": out["theta_dot"], "f_meas": out["f_normal"],
                    "x_des": ref["x_des"], "v_des": ref["v_des"], "a_des": ref["a_des"], "f_des": ref["f_des"],
                    "base_force": out["spring_force"], "base_pos": out["base_pos"], "base_vel": out["base_vel"],
                    "c": c, "p": pm})
    tau_cmd = co["tau"]
    tau, x_next = hold_and_step(F["rk4"], x, tau_cmd, tau_cmd_prev, use_prev, q, h, n_substeps)
    row = ca.vertcat(*planar_row(out, co, ref, tau, null, p), out["base_pos"], out["base_vel"], out["spring_force"],
                     out["base_energy"], out["f_contact"])
    names = ["x", "tau_prev", "tau_cmd_prev", "use_previous", "t", "q", "c", "w", "h", "pm"]
    return ca.Function("flex_sample", [x, tau_prev, tau_cmd_prev, use_prev, t, q, c, w, h, pm],
                       [row, x_next, tau, tau_cmd], names, ["row", "x_next", "tau", "tau_cmd"])


def simulate(scenario, delay: bool | None = None, progress: bool = True, label: str | None = None) -> Table:
    """Run a flex scenario (``refsim.simulate``'s rules, ``UnstableRun`` included; ``refsim.sample_loop``)."""
    s = scenario
    delay = s.delay if delay is None else bool(delay)
    n = len(s.theta0)
    fn = sample_function(s.controller, s.n_substeps, s.n_waypoints)
    h = s.sampling_period / s.n_substeps
    q, c, w = ca.DM(np.asarray(s.q)), ca.DM(np.asarray(s.c)), ca.DM(np.asarray(s.w))
    pm = ca.DM(np.asarray(s.p))
    return sample_loop(s, flex_columns(n), n, delay, ca.DM(flex_x0(s)),
                       lambda x, tau_prev, tau_cmd_prev, use_prev, t: fn(x, tau_prev, tau_cmd_prev, use_prev, t,
                                                                          q, c, w, h, pm),
                       progress=progress, label=label)


# ------------------------------------------------------------------ figures

FLEX_FIGURE_UNITS = {
    "max_world_tangential_error": "m", "max_world_normal_error": "m", "peak_base_displacement": "m",
    "peak_base_vibration": "m", "max_vibration_energy": "J", "vibration_energy_half_cycle": "J",
    "vibration_energy_end_of_motion": "J", "vibration_energy_final": "J", "vibration_decay_rate": "1/s",
    "world_gap_to_fixed": "m", "fixed_base_tangential_error": "m", "force_gap_to_fixed": "N",
}


def world_task(table: Table, s) -> tuple[np.ndarray, np.ndarray]:
    """(arc length x, distance error rho - r) of the world EE on the surface, from the plant's ee_x, ee_z and the
    scenario's surface (the controller's task frame, here in numpy)."""
    cx, cz = s.value("controller.surface.centre_x"), s.value("controller.surface.centre_z")
    r, a0 = s.value("controller.surface.radius"), s.value("controller.surface.origin_angle")
    sign = 1 - 2 * s.value("controller.surface.convex")
    rx, rz = table["ee_x"] - cx, table["ee_z"] - cz
    rho = np.hypot(rx, rz)
    ux, uz = rx / rho, rz / rho
    u0x, u0z = math.cos(a0), math.sin(a0)
    phi = sign * np.arctan2(u0x * uz - u0z * ux, u0x * ux + u0z * uz)
    return r * phi, rho - r


def motion_end(s) -> float:
    """The end of the reference's last segment (t_start + the durations)."""
    names = [p.name for p in trajectory_parameters(s.n_waypoints)]
    w = dict(zip(names, s.w))
    return float(w["traj.t_start"] + sum(w[f"traj.duration{i}"] for i in range(1, s.n_waypoints)))


def vibration(table: Table, s) -> tuple[np.ndarray, np.ndarray]:
    """(|p_B - p_eq|, E_vib) per sample: the base's displacement from its quasi-static position p_eq = F_E / K_b
    (where the springs alone would hold the contact force F_E of that sample) and its vibration energy
    E_vib = 1/2 m_b |V_B|^2 + 1/2 K_b |p_B - p_eq|^2. Any law that presses with 10 N deflects the base by
    |F_E| / K_b (0.33 mm); what a law adds is the vibration about it."""
    K, m_b = s.value("plant.base.stiffness"), s.value("plant.base.mass")
    dx = table["base_x"] - table["f_contact_x"] / K
    dz = table["base_z"] - table["f_contact_z"] / K
    E = 0.5 * m_b * (table["base_v_x"] ** 2 + table["base_v_z"] ** 2) + 0.5 * K * (dx ** 2 + dz ** 2)
    return np.hypot(dx, dz), E


def compute_metrics(table: Table, s) -> dict[str, float]:
    """The planar figures (joint space, force; ``max_tangential_error`` is the controller's own view) plus the
    world-frame tracking errors and the base's vibration (``vibration``): peak |p_B| and |p_B - p_eq|, E_vib at
    the half cycle, at the end of the motion and at the end of the run, and its decay rate after the motion
    (minus the least-squares slope of log E_vib over [end of motion, end of run])."""
    m = planar_metrics(table, kind=s.controller, half_cycle_time=s.half_cycle_time, study2=False)
    t = table["t"]
    xw, dn = world_task(table, s)
    m["max_world_tangential_error"] = float(np.max(np.abs(table["x_des"] - xw)))
    m["max_world_normal_error"] = float(np.max(np.abs(dn)))
    dev, E = vibration(table, s)
    t_end = motion_end(s)
    m["peak_base_displacement"] = float(np.max(np.hypot(table["base_x"], table["base_z"])))
    m["peak_base_vibration"] = float(np.max(dev))
    m["max_vibration_energy"] = float(np.max(E))
    m["vibration_energy_half_cycle"] = at(t, E, s.half_cycle_time)
    m["vibration_energy_end_of_motion"] = at(t, E, t_end)
    m["vibration_energy_final"] = float(E[-1])
    sel = (t >= t_end - 1e-9) & (E > 0)
    if np.count_nonzero(sel) >= 2 and t[-1] > t_end:
        m["vibration_decay_rate"] = float(-np.polyfit(t[sel], np.log(E[sel]), 1)[0])
    else:
        m["vibration_decay_rate"] = math.nan
    return m


# ------------------------------------------------------------------ "as if the base were fixed"

def fixed_base_scenario(s):
    """The same law on the fixed base: study 1's scenario of the controller kind, with the flex scenario's stop
    time, gains and null-space terms (k_rl, k_null; the base-damping term has no counterpart) and the plant's
    base.mass (so the RNS-C law's m0 is the same)."""
    keep = ("kp", "kd", "kf", "k_null") + (("k_rl",) if s.controller == "rns" else ())
    ov = {k: s.value(f"controller.{k}") for k in keep}
    ov["base.mass"] = s.value("plant.base.mass")
    return load_scenario(f"study1-{s.controller}", stop_time=s.stop_time, **ov)


def fixed_base_gap(table: Table, s) -> dict[str, float]:
    """max over the run of |e_flex(t) - e_fixed(t)| for the world tangential error e = x_des - x and of
    |f_flex(t) - f_fixed(t)| for the normal force, e_fixed, f_fixed from ``fixed_base_scenario`` (reference
    simulation): how far the flexible base moves the EE's tracking away from the fixed base's."""
    fixed = simulate_fixed(fixed_base_scenario(s), progress=False)
    n = min(len(fixed), len(table))
    xw, _ = world_task(table, s)
    e_flex = (table["x_des"] - xw)[:n]
    e_fixed = (fixed["x_des"] - fixed["x"])[:n]
    return {"world_gap_to_fixed": float(np.max(np.abs(e_flex - e_fixed))),
            "fixed_base_tangential_error": float(np.max(np.abs(e_fixed))),
            "force_gap_to_fixed": float(np.max(np.abs(table["f_normal"][:n] - fixed["f_normal"][:n])))}


def flex_settable(s) -> list[tuple]:
    """The flex-only names ``--set`` accepts for the flex scenario ``s`` (for ``rnsfmu params``): (group, name,
    value, unit, description) of the base's springs and of the laws' flexible-base options."""
    plant, ctrl = flex_plant(), flex_controller(s.controller)
    n_fixed = len(plant.params) - len(FLEX_PLANT_KEYS)
    rows = [("surface/plant", prm.name, float(v), prm.unit, prm.description)
            for prm, v in zip(plant.params[n_fixed:], s.q[n_fixed:])]
    n0 = len(ctrl.fixed_params)
    rows += [("controller", prm.name, float(v), prm.unit, prm.description)
             for prm, v in zip(ctrl.params[n0:], s.c[n0:])]
    return rows
