"""The planar family: the paper's 3R arm in its plane (studies 1 and 2; docs/planar-study.md).

Its modules: the system (``system``: trajectory -> controller <-> plant as SSP, and a run's signals -> its table;
``sensor``: the same with the noise sensor), the reference simulation and the figures (``study``), the report
(``report``: the table beside the paper's figures, Figs. 4-8). Its scenarios are the ``[defaults]`` tables that
``rnsfmu.scenarios`` resolves (``resolve_planar``). ``FAMILY`` delegates to them; ``settable`` lists the names
``--set`` accepts.
"""
from __future__ import annotations

import numpy as np

from . import report, sensor, study, system
from ...controller.laws import controller_parameters
from ...controller.trajectory import trajectory_parameters
from ...family import Family
from ...fmu.models import all_specs
from ...scenarios import SETTINGS, TRAJECTORY_KEYS, load_scenario, plant_system, resolve_planar
from ...settable import Settable, setting_rows, text

TRAJECTORY_INFO = {          # the list forms of the planar trajectory (scenarios.TRAJECTORY_KEYS)
    "waypoints_deg": ("deg", "arc angles of the EE from the start point, a list (one replaces waypoints)"),
    "waypoints": ("rad", "arc angles of the EE from the start point, a list (one replaces waypoints_deg)"),
    "durations": ("s", "duration of each spline segment, a list"),
}


def settable(s, extra=()) -> list[Settable]:
    """The names ``--set`` accepts for the resolved planar scenario ``s`` (``scenarios.SETTINGS``,
    ``TRAJECTORY_KEYS``, the plant's, controller's and trajectory's parameters, the controller's model);
    ``extra`` rows go after the trajectory's list forms (the flexible base's)."""
    plant = plant_system(s.arm)
    n = len(s.theta0)
    rule = s.settings.get("theta_dot0", "zero")
    values = {"description": s.description, "arm": s.arm, "controller": s.controller, "stop_time": s.stop_time,
              "sampling_period": s.sampling_period, "substep": s.substep, "delay": s.delay,
              "theta0_deg": np.degrees(s.theta0), "theta_dot0": rule if isinstance(rule, str) else list(rule),
              "theta_dot0_a": s.settings.get("theta_dot0_a", [10.0] * n)}
    rows = setting_rows(s, SETTINGS, values)
    for i, (prm, v) in enumerate(zip(plant.params, s.q)):
        rows.append(Settable("arm" if i < s.arm_np else "surface/plant", prm.name, text(v), prm.unit,
                             prm.description + ("; the controller's follows (controller.NAME: its own only)"
                                                if prm.name in s.controller_names else "")))
    for prm, v in zip(controller_parameters(s.controller), s.c):
        if prm.name not in plant.names:
            rows.append(Settable("controller", prm.name, text(v), prm.unit, prm.description))
    w = dict(zip(s.trajectory_names, s.w))
    wp = [w[f"traj.waypoint{i}"] for i in range(s.n_waypoints)]
    lists = {"waypoints_deg": np.degrees(wp), "waypoints": wp,
             "durations": [w[f"traj.duration{i}"] for i in range(1, s.n_waypoints)]}
    for key in TRAJECTORY_KEYS:
        if f"traj.{key}" in w:
            continue                                   # an alias of traj.KEY (below)
        unit, what = TRAJECTORY_INFO.get(key, ("", ""))
        rows.append(Settable("trajectory", key, text(lists.get(key, "")), unit, what))
    rows += list(extra)
    for prm in trajectory_parameters(s.n_waypoints):
        short = prm.name[len("traj."):]
        rows.append(Settable("trajectory", prm.name, text(w[prm.name]), prm.unit, prm.description,
                             aliases=(short,) if short in TRAJECTORY_KEYS else ()))
    for prm, v in zip(plant.arm.layout.parameters, s.p):
        rows.append(Settable("model", f"model.{prm.name}", text(v), prm.unit,
                             f"the controller's model of the arm (the plant keeps the true one): {prm.description}"))
    return rows


class Planar(Family):
    name = "planar"
    title = "planar (the paper's 3R arm)"
    modules = ("rnsfmu.families.planar.system", "rnsfmu.families.planar.sensor", "rnsfmu.families.planar.study",
               "rnsfmu.families.planar.report", "rnsfmu.scenarios")
    noise_names = sensor.NOISE_NAMES

    def resolve(self, name, raw, overrides):
        return resolve_planar(name, raw, overrides)

    def settable(self, scenario):
        return settable(scenario)

    def fmu_specs(self, scenario):
        return all_specs()

    def pack(self, scenario, fmu_dir, out_dir):
        return system.build_ssp(scenario, fmu_dir, out_dir)

    def noisy_ssp(self, scenario, fmu_dir, out_dir, build=True):
        if build:
            sensor.build_sensor_fmu(fmu_dir, len(scenario.theta0))
        return sensor.build_noisy_ssp(scenario, fmu_dir, out_dir)

    def reference(self, scenario, delay=None, progress=True):
        return study.simulate(scenario, delay=delay, progress=progress)

    def table(self, raw, scenario=None):
        return system.table(raw)

    def metrics(self, table, scenario=None):
        if scenario is None:
            return study.compute_metrics(table)
        return study.compute_metrics(table, kind=scenario.controller,
                                              half_cycle_time=scenario.half_cycle_time)

    def recognizes(self, raw):
        return True                    # the paper's system: what a run that no other family claims is

    def report_scenarios(self, name, overrides, periods=None):
        return {name: load_scenario(name, **overrides)}

    def format_table(self, runs, engine):
        return report.format_table(runs, engine)

    def plot(self, runs, out_dir):
        return report.plot_all(runs, out_dir)


FAMILY = Planar()
