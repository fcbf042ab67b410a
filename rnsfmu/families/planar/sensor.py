"""The planar system with measurement noise: trajectory -> controller <-> sensor <-> plant.

The same system as ``rnsfmu.families.planar.system`` with the sensor FMU (``rnsfmu.fmu.sensor_model``, ``rnsfmu_sensor``)
on the plant's theta_dot[k] and f_normal before they reach the controller (theta[k] and base_force_* go
directly). Its parameters ``noise.theta_dot_std``, ``noise.f_std``, ``noise.seed`` default to 0: the system
then runs exactly as the one without the sensor. ``rnsfmu sweep`` packs it when a sweep varies a ``noise.``
name.
"""
from __future__ import annotations

from pathlib import Path

from ...fmu.builder import build_fmu
from ...fmu.sensor_model import SENSOR_FMU, sensor_spec
from ...scenarios import plant_system
from .system import find_fmus, connections, fmu_identifiers, pack

NOISE_NAMES = ("noise.theta_dot_std", "noise.f_std", "noise.seed")


def sensor_connections(n: int, axes=("x", "z")) -> list[tuple[str, str, str, str]]:
    """``planar_system.connections`` with plant.theta_dot[k] and plant.f_normal routed through the sensor."""
    out = []
    for a, ac, b, bc in connections(n, axes):
        if a == "plant" and b == "controller" and (ac.startswith("theta_dot[") or ac == "f_normal"):
            into = "f_in" if ac == "f_normal" else ac.replace("theta_dot[", "theta_dot_in[")
            out += [(a, ac, "sensor", into), ("sensor", bc, "controller", bc)]
        else:
            out.append((a, ac, b, bc))
    return out


def build_sensor_fmu(fmu_dir, n: int = 3) -> Path:
    return build_fmu(sensor_spec(n), Path(fmu_dir))


def build_noisy_ssp(scenario, fmu_dir, out_dir) -> Path:
    """``<out_dir>/<scenario name>.ssp`` of a resolved planar scenario with the sensor (its FMUs in ``fmu_dir``)."""
    s = scenario
    if s.family != "planar":
        from ...scenarios import ScenarioError
        raise ScenarioError(f"scenario {s.name!r}: measurement noise (noise.*) is for the planar scenarios only")
    ids = dict(fmu_identifiers(s.controller))
    ids = {"trajectory": ids["trajectory"], "controller": ids["controller"], "sensor": SENSOR_FMU,
           "plant": ids["plant"]}
    axes = ["xyz"[i] for i in plant_system(s.arm).desc.plane]
    return pack(s, find_fmus(s, fmu_dir, ids), sensor_connections(len(s.theta0), axes), out_dir)
