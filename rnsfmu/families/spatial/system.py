"""The spatial study's system: path -> controller <-> plant, as SSP 1.0, and a run's signals -> the study's Table.

``build_spatial_ssp(scenario, fmu_dir, out_dir)`` packs ``<out_dir>/<scenario>.ssp`` from the resolved
scenario (the one source of every number) and the FMUs of its arm (``rnsfmu.fmu.spatial_models``, built into
``fmu_dir``); the archive is generic SSP (``rnsfmu.ssp.sspxml``) that any engine runs. Connections: path
p_des_*, v_des_*, a_des_*, f_des -> controller; plant theta[k], theta_dot[k], f_normal (-> f_meas),
base_force_*, base_moment_* -> controller; controller tau[k] -> plant.
With a sensor (a scenario's ``sensor`` table or a ``sensor.*`` override: ``rnsfmu.fmu.sensor_model.arm_sensor_spec``,
FMU ``rnsfmu_sensor_n<n>``) the plant's theta[k], theta_dot[k] and f_normal reach the controller through it
(theta_in[k], theta_dot_in[k], f_in -> theta[k], theta_dot[k], f_meas: encoder quantisation, low-pass and noise,
a delay of whole samples); the base wrench goes directly. All its parameters 0: the same run as without it under
Gauss-Seidel (the runner orders the feedthrough sensor after the plant); under Jacobi (``delay``, libcosim) every
connection waits one step, so the sensor adds one sample to the loop.
``table(raw, scenario)`` turns a run's recorded signals ('component.variable') into the Table of
``rnsfmu.families.spatial.study`` (same columns and semantics as its reference simulation).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ...fmu.sensor_model import arm_sensor_identifier
from ...fmu.spatial_models import identifiers
from ...fmu.wiring import spatial_connections
from ...metrics import Table
from .scenarios import table_plant
from .study import add_derived, record_columns
from ...ssp import sspxml
from ...ssp.sspxml import SSPError

COMPONENTS = ("path", "controller", "plant")
XYZ = "xyz"


def has_sensor(scenario) -> bool:
    """Whether the scenario's system has the sensor FMU between plant and controller."""
    return "sensor" in scenario.settings


def fmu_identifiers(scenario) -> dict[str, str]:
    ids = identifiers(scenario.arm)
    out = {"path": ids["path"], "controller": ids[scenario.controller]}
    if has_sensor(scenario):
        out["sensor"] = arm_sensor_identifier(len(scenario.theta0))
    out["plant"] = ids["plant"]
    return out


def connections(n: int) -> list[tuple[str, str, str, str]]:
    """The study's connections: the FMUs' wiring (``fmu.wiring.spatial_connections``, which their documentation
    describes too)."""
    return spatial_connections(n)


def sensor_connections(n: int) -> list[tuple[str, str, str, str]]:
    """``connections(n)`` with plant theta[k], theta_dot[k], f_normal routed through the sensor."""
    out = []
    for a, ac, b, bc in connections(n):
        if a == "plant" and b == "controller" and (ac.startswith(("theta[", "theta_dot[")) or ac == "f_normal"):
            into = "f_in" if ac == "f_normal" else ac.replace("[", "_in[", 1)
            out += [(a, ac, "sensor", into), ("sensor", bc, "controller", bc)]
        else:
            out.append((a, ac, b, bc))
    return out


def parameter_values(s) -> dict[str, dict[str, float]]:
    """component -> {FMU parameter name: value}, all from the resolved scenario."""
    v = s.fmu_values()
    out = {"path": v["reference"], "controller": v["controller"], "plant": v["plant"]}
    if has_sensor(s):
        out["sensor"] = dict(s.settings["sensor"])
    return out


def build_spatial_ssp(s, fmu_dir, out_dir) -> Path:
    """Pack ``<out_dir>/<s.name>.ssp`` for the resolved spatial scenario ``s``."""
    fmu_dir = Path(fmu_dir)
    fmus = {}
    for comp, mid in fmu_identifiers(s).items():
        f = fmu_dir / f"{mid}.fmu"
        if not f.is_file():
            raise SSPError(f"{f}: no such FMU (the {comp} of scenario {s.name!r}); `rnsfmu run {s.name}` builds "
                           f"them (or `rnsfmu build --arm NAME` / `--urdf ...`)")
        fmus[comp] = f
    n = len(s.theta0)
    return sspxml.pack_fmus(Path(out_dir) / f"{s.name}.ssp", s.name, fmus, parameter_values(s),
                            sensor_connections(n) if has_sensor(s) else connections(n), s.description or s.name,
                            0.0, s.stop_time,
                            s.sampling_period)


def table(raw, arm: str) -> Table:
    """The spatial study's Table from a run's signals (see the module docstring); ``arm`` names the arm."""
    plant = table_plant(arm)
    n = plant.n
    idx = {c: i for i, c in enumerate(raw.columns)}
    source = {f"{q}[{k}]": f"plant.{q}[{k}]" for q in ("theta", "theta_dot") for k in range(1, n + 1)}
    source.update({f"ee_{a}": f"plant.ee_{a}" for a in XYZ})
    source["f_normal"] = "plant.f_normal"
    source.update({f"base_{w}_{a}": f"plant.base_{w}_{a}" for w in ("force", "moment") for a in XYZ})
    source.update({f"tau[{k}]": f"plant.tau[{k}]" for k in range(1, n + 1)})
    source.update({f"tau_cmd[{k}]": f"controller.tau[{k}]" for k in range(1, n + 1)})
    for d in ("saturated", "damping_active", "damping_factor", "cond_mobility", "kinetic_energy", "position_error", "orientation_error", "force_error"):
        source[d] = f"controller.{d}"
    source.update({f"F_B_{w}_{a}": f"controller.F_B_{w}_{a}" for w in ("force", "moment") for a in XYZ})
    source.update({f"{r}_{a}": f"path.{r}_{a}" for r in ("p_des", "v_des", "a_des") for a in XYZ})
    source["f_des"] = "path.f_des"
    columns = record_columns(n)
    data = np.full((len(raw.time), len(columns)), np.nan)
    for j, c in enumerate(columns):
        if c == "t":
            data[:, j] = raw.time
        elif c in source:
            if source[c] not in idx:
                raise SSPError(f"the run recorded no signal {source[c]!r}")
            data[:, j] = raw.data[:, idx[source[c]]]
    pp = raw.parameters["plant"]
    add_derived(columns, data, arm, np.array([pp[name] for name in plant.arm.layout.names]))
    return Table(columns, data)
