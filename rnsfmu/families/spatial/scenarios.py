"""The spatial scenarios (an arm's TCP wiping a plane), resolved into the same :class:`Scenario` as the planar ones.

``[spatial_defaults]`` of scenarios.toml, then ``[scenarios.NAME]``, then the overrides (``--set``):

* settings ``SETTINGS``: arm (a known arm's name or a URDF arm table, ``plant.arms.urdf_arm``), controller,
  stop_time, sampling_period, substep, delay, ``theta0`` [rad] (or ``theta0_deg``; default: the arm's start
  pose), ``theta_dot0`` ("zero" or n joint rates);
* ``plant``: the arm's and the table's parameters (``TablePlant.names``); ``surface.point_*`` defaults to
  the TCP at theta0, so the table passes through the start point;
* ``controller_parameters``: the task's and the law's (``SpatialTaskController.names``); ``surface.normal_*``
  and ``fci_gravity`` follow the plant's, ``orient.*`` defaults to the TCP orientation at theta0 and ``q_posture[k]`` to theta0;
* ``path``: ``t_start``, ``f_peak``, ``t_ramp``, ``t_force`` and ``segments`` (a list of tables with kind,
  duration, a, b, angle_deg or angle); the start point is the TCP at theta0, the normal the plant's;
  single entries by their FMU names (``seg1.duration``, ``path.t_start`` ...);
* ``model``: the controller's own arm model, by arm parameter name (``model.base.mass`` on the command line);
  by default the plant's arm parameters;
* ``sensor``: the sensor FMU between plant and controller (``rnsfmu.fmu.sensor_model.ARM_SENSOR_NAMES``; any
  ``sensor.NAME`` override, or a sensor parameter's bare name, adds it); without it the system has no sensor.

Override names: a setting, a plant, controller or path parameter name (``plant.``/``controller.`` to choose
when both have it, e.g. ``surface.normal_z`` sets the plant's and the others follow), ``model.NAME``.
"""
from __future__ import annotations

import copy
import functools
import math
from types import MappingProxyType

import numpy as np

from ...controller.laws import KINDS
from ...controller.path import N_SEGMENTS, path_parameters
from ...controller.spatial_task import SpatialTaskController, matrix_to_rpy
from ...plant.arms import arm_description, resolve_arm
from ...plant.description import DescriptionError
from ...plant.table import TablePlant
from ...fmu.sensor_model import ARM_SENSOR_NAMES, arm_sensor_values
from ...scenarios import (MAX_SAMPLES, SINGULAR_SV, Scenario, ScenarioError, arm_functions, boolean, check_parameters,
                          number, numbers, readonly, steps)

SETTINGS = ("description", "arm", "controller", "stop_time", "sampling_period", "substep", "delay", "theta0",
            "theta0_deg", "theta_dot0")
PATH_KEYS = ("t_start", "f_peak", "t_ramp", "t_force", "segments")


@functools.lru_cache(maxsize=None)
def table_plant(arm: str) -> TablePlant:
    return TablePlant(arm_description(arm))


@functools.lru_cache(maxsize=None)
def task_controller(arm: str, kind: str) -> SpatialTaskController:
    return SpatialTaskController(arm_description(arm), kind)


def parameter_names(arm: str, kind: str) -> tuple[list[str], list[str], list[str], list[str]]:
    plant = table_plant(arm)
    return (plant.names, task_controller(arm, kind).names, [p.name for p in path_parameters(N_SEGMENTS)],
            [p.name for p in plant.arm.layout.parameters])


def apply_overrides(raw: dict, overrides: dict) -> dict:
    raw = copy.deepcopy(raw)
    for sub in ("controller_parameters", "path", "plant", "model"):
        raw.setdefault(sub, {})
    items = {k.replace("__", "."): v for k, v in overrides.items()}
    for key in ("arm", "controller"):
        if key in items:
            raw[key] = items.pop(key)
    if raw.get("controller") not in KINDS:
        raise ScenarioError(f"unknown controller {raw.get('controller')!r}; valid: {', '.join(KINDS)}")
    try:
        pnames, cnames, wnames, anames = parameter_names(resolve_arm(raw.get("arm", "panda")), raw["controller"])
    except DescriptionError as exc:
        raise ScenarioError(str(exc)) from None
    for key, value in items.items():
        if key in SETTINGS:
            raw[key] = value
        elif key.startswith("model.") and key[6:] in anames:
            raw["model"][key[6:]] = value
        elif key.startswith("plant.") and key[6:] in pnames:
            raw["plant"][key[6:]] = value
        elif key.startswith("controller.") and key[11:] in cnames:
            raw["controller_parameters"][key[11:]] = value
        elif key in pnames:
            raw["plant"][key] = value
        elif key in cnames:
            raw["controller_parameters"][key] = value
        elif key in wnames or key in PATH_KEYS or (key.startswith("path.") and key[5:] in PATH_KEYS):
            raw["path"][key[5:] if key.startswith("path.") and key[5:] in PATH_KEYS else key] = value
        elif key in ARM_SENSOR_NAMES or (key.startswith("sensor.") and key[7:] in ARM_SENSOR_NAMES):
            raw.setdefault("sensor", {})[key[7:] if key.startswith("sensor.") else key] = value   # the sensor FMU
        else:
            raise ScenarioError(f"unknown parameter {key!r}; valid names: settings: {', '.join(SETTINGS)}; "
                                f"path: {', '.join(PATH_KEYS)}, {', '.join(wnames)}; controller: {', '.join(cnames)}; "
                                f"plant: {', '.join(pnames)}; model.NAME for: {', '.join(anames)}; "
                                f"sensor: {', '.join(ARM_SENSOR_NAMES)}")
    return raw


def _segments(value, name: str) -> list[dict]:
    if not isinstance(value, (list, tuple)):
        raise ScenarioError(f"scenario {name!r}: path.segments must be a list of tables, got {value!r}")
    out = []
    for i, seg in enumerate(value, start=1):
        if not isinstance(seg, dict):
            raise ScenarioError(f"scenario {name!r}: path segment {i} must be a table, got {seg!r}")
        unknown = set(seg) - {"kind", "duration", "a", "b", "angle", "angle_deg"}
        if unknown:
            raise ScenarioError(f"scenario {name!r}: path segment {i}: unknown entries {sorted(unknown)}; valid: "
                                f"kind, duration, a, b, angle, angle_deg")
        d = {"kind": str(seg.get("kind", "pause"))}
        for k in ("duration", "a", "b", "angle"):
            if k in seg:
                d[k] = number(seg[k], f"path segment {i} {k}")
        if "angle_deg" in seg:
            d["angle"] = math.radians(number(seg["angle_deg"], f"path segment {i} angle_deg"))
        out.append(d)
    return out


def _check_pose(desc, arm_model, theta0, p, name):
    """Refuse an arm of fewer than 6 joints, a singular start pose (the 6xn Jacobian loses rank) and one outside
    the joint ranges."""
    if desc.n < 6:
        raise ScenarioError(f"scenario {name!r}: arm {desc.name!r} has {desc.n} joints; the 6-D pose task (TCP in "
                            f"the plane, force along the normal, orientation held) needs at least 6")
    J = np.array(arm_functions(arm_model)["J6"](theta0, p))
    sv = np.linalg.svd(J, compute_uv=False)
    if sv[-1] < SINGULAR_SV * sv[0]:
        raise ScenarioError(f"scenario {name!r}: theta0 = {np.round(theta0, 6).tolist()} rad is a singular "
                            f"configuration (smallest singular value of the TCP Jacobian {sv[-1]:.3g}, {sv[-1] / sv[0]:.3g} "
                            f"of the largest; it must be >= {SINGULAR_SV:g})")
    for k, (j, q) in enumerate(zip(desc.joints, theta0), start=1):
        if not j.lower <= q <= j.upper:
            raise ScenarioError(f"scenario {name!r}: theta0[{k}] = {q:.6g} rad is outside the range of joint "
                                f"{j.name} [{j.lower:g}, {j.upper:g}] rad")


def resolve_spatial(name: str, raw: dict, overrides: dict) -> Scenario:
    """The spatial scenario ``name`` from its merged TOML entries ``raw`` and the ``overrides``."""
    raw = apply_overrides(raw, overrides)
    unknown = set(raw) - set(SETTINGS) - {"controller_parameters", "path", "plant", "model", "sensor"}
    if unknown:
        raise ScenarioError(f"scenario {name!r}: unknown entries {sorted(unknown)}; valid: {', '.join(SETTINGS)}, "
                            f"controller_parameters, path, plant, model, sensor")
    arm_name, kind = resolve_arm(raw.get("arm", "panda")), raw["controller"]
    plant = table_plant(arm_name)
    desc, arm = plant.desc, plant.arm
    n = desc.n
    if "theta0" in raw and "theta0_deg" in raw:
        raise ScenarioError(f"scenario {name!r}: give theta0 (rad) or theta0_deg, not both")
    theta0 = (np.radians(numbers(raw["theta0_deg"], "theta0_deg", n)) if "theta0_deg" in raw else
              numbers(raw.get("theta0", desc.q0 if desc.q0 is not None else np.zeros(n)), "theta0", n))
    rule = raw.get("theta_dot0", "zero")
    theta_dot0 = np.zeros(n) if isinstance(rule, str) and rule.strip() == "zero" else numbers(rule, "theta_dot0", n)

    # plant: the table through the TCP at theta0 unless given
    pvals = {k: number(v, f"plant parameter {k}") for k, v in raw["plant"].items()}
    for k in pvals:
        if k not in plant.names:
            raise ScenarioError(f"scenario {name!r}: unknown plant parameter {k!r}; valid: {', '.join(plant.names)}")
    q = plant.vector(**pvals)
    p_arm = q[:arm.np]
    fns = arm_functions(arm)
    tcp, R_tcp = (np.array(v) for v in fns["ee"](theta0, p_arm))
    tcp = tcp.ravel()
    for i, a in enumerate("xyz"):
        if f"surface.point_{a}" not in pvals:
            q[plant.names.index(f"surface.point_{a}")] = tcp[i]
    check_parameters(plant.params, q, name, "plant")
    normal = np.array([q[plant.names.index(f"surface.normal_{a}")] for a in "xyz"])
    if np.linalg.norm(normal) < 1e-9:
        raise ScenarioError(f"scenario {name!r}: the surface normal {normal.tolist()} is zero")

    # the controller's model of the arm
    model = np.array(p_arm, dtype=float)
    anames = [p.name for p in arm.layout.parameters]
    for k, v in raw["model"].items():
        if k not in anames:
            raise ScenarioError(f"scenario {name!r}: unknown model parameter {k!r}; valid: {', '.join(anames)}")
        model[anames.index(k)] = number(v, f"model parameter {k}")
    check_parameters(arm.layout.parameters, model, name, "model")
    _check_pose(desc, arm, theta0, p_arm, name)

    # controller
    ctrl = task_controller(arm_name, kind)
    cvals = {p.name: p.value for p in ctrl.params}
    rpy = matrix_to_rpy(R_tcp)
    cvals.update({f"surface.normal_{a}": normal[i] for i, a in enumerate("xyz")})
    cvals.update({f"orient.{k}": rpy[i] for i, k in enumerate(("roll", "pitch", "yaw"))})
    cvals.update({f"q_posture[{k}]": theta0[k - 1] for k in range(1, n + 1)})
    if "fci_gravity" in plant.names and "fci_gravity" in cvals:      # the FCI convention: the law follows the plant
        cvals["fci_gravity"] = q[plant.names.index("fci_gravity")]
    for k, v in raw["controller_parameters"].items():
        if k not in cvals:
            raise ScenarioError(f"scenario {name!r}: unknown {kind} controller parameter {k!r}; valid: "
                                f"{', '.join(ctrl.names)}")
        cvals[k] = number(v, f"controller parameter {k}")
    c = np.array([cvals[k] for k in ctrl.names])
    check_parameters(ctrl.params, c, name, f"{kind} controller")

    # path
    path = dict(raw["path"])
    segments = _segments(path.pop("segments", []), name)
    try:
        wparams = path_parameters(N_SEGMENTS, start=tcp, normal=normal, segments=segments)
    except DescriptionError as exc:
        raise ScenarioError(f"scenario {name!r}: {exc}") from None
    wnames = [p.name for p in wparams]
    wvals = {p.name: p.value for p in wparams}
    for k, v in path.items():
        full = f"path.{k}" if f"path.{k}" in wvals else k
        if full not in wvals:
            raise ScenarioError(f"scenario {name!r}: unknown path entry {k!r}; valid: {', '.join(PATH_KEYS)}, "
                                f"{', '.join(wnames)}")
        wvals[full] = number(v, f"path {k}")
    w = np.array([wvals[k] for k in wnames])
    check_parameters(wparams, w, name, "path")

    stop_time = number(raw.get("stop_time", 15.0), "stop_time")
    ts = number(raw.get("sampling_period", 1e-3), "sampling_period")
    h = number(raw.get("substep", 1e-4), "substep")
    n_samples, n_sub = steps(stop_time, ts, h)
    assert n_samples <= MAX_SAMPLES
    settings = {k: raw[k] for k in SETTINGS if k in raw}
    settings.update({k: copy.deepcopy(raw[k]) for k in ("controller_parameters", "path", "plant", "model")})
    if "sensor" in raw:                     # the sensor FMU between plant and controller (rnsfmu.families.spatial.system)
        if not isinstance(raw["sensor"], dict):
            raise ScenarioError(f"scenario {name!r}: sensor must be a table of sensor parameters, got {raw['sensor']!r}")
        try:
            settings["sensor"] = arm_sensor_values(raw["sensor"])
        except ValueError as exc:
            raise ScenarioError(f"scenario {name!r}: {exc}") from None
    return Scenario(
        name=name, description=str(raw.get("description", "")), arm=arm_name, controller=kind,
        delay=boolean(raw.get("delay", False), "delay"), stop_time=stop_time, sampling_period=ts, substep=h,
        n_samples=n_samples, n_substeps=n_sub, theta0=readonly(theta0), theta_dot0=readonly(theta_dot0),
        plant_names=tuple(plant.names), q=readonly(q), arm_np=arm.np, controller_names=tuple(ctrl.names), c=readonly(c),
        n_waypoints=0, trajectory_names=tuple(wnames), w=readonly(w), settings=MappingProxyType(settings),
        family="spatial", n_segments=N_SEGMENTS, model=None if np.array_equal(model, p_arm) else readonly(model))
