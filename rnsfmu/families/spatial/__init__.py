"""The spatial family: any serial URDF arm (the Panda, the FR3, ``--urdf``) with a 6-D pose task and the wiping
path (docs/spatial-study.md).

Its modules: scenarios (``scenarios``, the ``[spatial_defaults]`` tables), the system (``system``, with the
optional sensor FMU), the reference simulation and figures (``study``), the report (``report``) and the realism
study (``realism``: ``rnsfmu report --realism``). ``FAMILY`` delegates to them; ``settable`` lists the names
``--set`` accepts; ``file_scenario`` is what the figures need of a scenario, read off the run of a bare .ssp.
"""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from . import report as spatial_report, study as spatial_study, system as spatial_system
from ...controller.path import N_SEGMENTS, path_parameters
from ...family import Family
from ...fmu.sensor_model import arm_sensor_parameters, arm_sensor_spec
from ...fmu.spatial_models import arm_specs
from ...plant.arms import arm_description, resolve_arm
from ...settable import Settable, setting_rows, text
from ...ssp import SSPError
from .scenarios import PATH_KEYS, SETTINGS, parameter_names, resolve_spatial, table_plant, task_controller

PATH_INFO = {"segments": ("", "the path's segments, a list of tables {kind, duration, a, b, angle_deg}: only in a "
                              "--scenarios-file, not by --set")}


def settable(s) -> list[Settable]:
    """The names ``--set`` accepts for the resolved spatial scenario ``s`` (``spatial_scenarios.SETTINGS``,
    ``PATH_KEYS`` and its ``parameter_names``)."""
    plant = table_plant(s.arm)
    pnames, cnames, wnames, anames = parameter_names(s.arm, s.controller)
    rule = s.settings.get("theta_dot0", "zero")
    values = {"description": s.description, "arm": s.arm, "controller": s.controller, "stop_time": s.stop_time,
              "sampling_period": s.sampling_period, "substep": s.substep, "delay": s.delay, "theta0": s.theta0,
              "theta0_deg": np.degrees(s.theta0), "theta_dot0": rule if isinstance(rule, str) else list(rule)}
    rows = setting_rows(s, SETTINGS, values)
    shared = set(pnames)
    for i, (prm, v) in enumerate(zip(plant.params, s.q)):
        follows = prm.name in cnames or prm.name in wnames
        rows.append(Settable("arm" if i < s.arm_np else "surface/plant", prm.name, text(v), prm.unit,
                             prm.description + ("; the controller's and the path's follow" if follows else "")))
    for prm, v in zip(task_controller(s.arm, s.controller).params, s.c):
        if prm.name not in shared:
            rows.append(Settable("controller", prm.name, text(v), prm.unit, prm.description))
    w = dict(zip(s.trajectory_names, s.w))
    for prm in path_parameters(N_SEGMENTS):
        if prm.name in shared or prm.name in cnames:
            continue
        short = prm.name[len("path."):] if prm.name.startswith("path.") else None
        rows.append(Settable("path", prm.name, text(w[prm.name]), prm.unit, prm.description,
                             aliases=(short,) if short in PATH_KEYS else ()))
    for key in PATH_KEYS:
        if f"path.{key}" not in w:
            unit, what = PATH_INFO.get(key, ("", ""))
            rows.append(Settable("path", key, "(see the scenario)", unit, what, cli=key not in PATH_INFO))
    for prm, v in zip(plant.arm.layout.parameters, s.p):
        rows.append(Settable("model", f"model.{prm.name}", text(v), prm.unit,
                             f"the controller's model of the arm: {prm.description}"))
    assert {r.name for r in rows if r.group == "model"} == {f"model.{a}" for a in anames}
    sensor = s.settings.get("sensor", {})
    for var in arm_sensor_parameters():           # any of them puts the sensor FMU between plant and controller
        rows.append(Settable("sensor", var.name, text(sensor.get(var.name, var.start)), var.unit,
                             f"{var.description}; as sensor.{var.name} too; setting any sensor name adds the sensor "
                             f"FMU between plant and controller"))
    return rows


def arm_of(raw) -> str:
    """The arm of a spatial run, from its plant FMU's model identifier (rnsfmu_<arm>_plant)."""
    mid = raw.models.get("plant", "")
    if not (mid.startswith("rnsfmu_") and mid.endswith("_plant")):
        raise SSPError(f"the plant FMU {mid!r} is not an rnsfmu arm plant (rnsfmu_<arm>_plant)")
    return mid[len("rnsfmu_"):-len("_plant")]


def file_scenario(raw):
    """What the figures need of a scenario, read off a spatial run of an .ssp file (its parameters)."""
    arm = arm_of(raw)
    plant, path = raw.parameters["plant"], raw.parameters["path"]
    n = sum(1 for k in plant if k.startswith("theta0["))
    names = [p.name for p in path_parameters(N_SEGMENTS)]
    return SimpleNamespace(arm=arm, family="spatial", theta0=np.array([plant[f"theta0[{k}]"] for k in range(1, n + 1)]),
                           trajectory_names=names, w=np.array([path[k] for k in names]), n_segments=N_SEGMENTS,
                           stop_time=float(raw.time[-1]), controller=None)


class Spatial(Family):
    name = "spatial"
    title = "spatial (a 6-D pose task)"
    defaults = "spatial_defaults"
    modules = ("rnsfmu.families.spatial.scenarios", "rnsfmu.families.spatial.system", "rnsfmu.families.spatial.study",
               "rnsfmu.families.spatial.report", "rnsfmu.families.spatial.realism")
    analysis_refusal = ("is spatial: the linear analysis is of the planar studies' sampled loop (its task frame and "
                        "2-D mobility tensors); run it on a planar scenario")

    def resolve(self, name, raw, overrides):
        return resolve_spatial(name, raw, overrides)

    def settable(self, scenario):
        return settable(scenario)

    def fmu_specs(self, scenario):
        arm = resolve_arm(scenario.settings.get("arm", scenario.arm))       # a URDF arm: its table
        specs = arm_specs(arm_description(arm), name=arm)
        if spatial_system.has_sensor(scenario):                             # the sensor FMU (spatial_system)
            specs.append(arm_sensor_spec(len(scenario.theta0)))
        return specs

    def pack(self, scenario, fmu_dir, out_dir):
        return spatial_system.build_spatial_ssp(scenario, fmu_dir, out_dir)

    def reference(self, scenario, delay=None, progress=True):
        if spatial_system.has_sensor(scenario):
            raise SSPError(f"scenario {scenario.name!r} has a sensor (sensor.*), which the reference simulation does "
                           f"not model; run it with --engine fmpy or libcosim")
        return spatial_study.simulate(scenario, delay=delay, progress=progress)

    def table(self, raw, scenario=None):
        return spatial_system.table(raw, scenario.arm if scenario is not None else arm_of(raw))

    def metrics(self, table, scenario=None):
        return spatial_study.compute_metrics(table, scenario if scenario is not None else file_scenario(table.raw))

    def recognizes(self, raw):
        return any(c.startswith("path.") for c in raw.columns)

    def report_scenarios(self, name, overrides, periods=None):
        out = {}
        for period in periods or [None]:
            sc = spatial_report.spatial_scenario(name, overrides, period)
            out[sc.name] = sc
        return out

    def format_table(self, runs, engine):
        return spatial_report.format_spatial_table(runs, engine)

    def plot(self, runs, out_dir):
        return spatial_report.plot_spatial(runs, out_dir)


FAMILY = Spatial()
