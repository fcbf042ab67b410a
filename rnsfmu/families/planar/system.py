"""The planar studies' system: trajectory -> controller <-> plant, written from the scenario data.

The study layer's use of the generic SSP writer and runners (``rnsfmu.ssp``), which know no scenario;
the spatial study's counterpart is ``rnsfmu.families.spatial.system``.

``build_ssp(scenario, fmu_dir, out_dir)`` reads the scenario with ``load_scenario`` (the one
source of every number), the three FMUs' interfaces from their ``modelDescription.xml``, and
packs ``<out_dir>/<scenario>.ssp``::

    SystemStructure.ssd             components, typed connectors with units, connections,
                                    ssd:Units, DefaultExperiment (stop time + OSP step size)
    resources/<fmu>.fmu             plant, controller (RNS-C or OS-C), trajectory
    resources/<component>.ssv       one parameter set per component, named after the scenario

The data flow (``connections``): trajectory x_des, v_des, a_des, f_des -> controller; plant
theta[k], theta_dot[k], f_normal (-> f_meas), base_force_* -> controller; controller tau[k] ->
plant. ``table(raw)`` turns a run's recorded signals into the reference simulation's
:class:`rnsfmu.metrics.Table` (same columns, same semantics as ``rnsfmu.families.planar.study``).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ...fmu.wiring import planar_connections
from ...metrics import Table
from .study import record_columns
from .study import nullspace_function
from ...scenarios import load_scenario, plant_system
from ...ssp import sspxml
from ...ssp.sspxml import SSPError

COMPONENTS = ("trajectory", "controller", "plant")          # data-flow order, also the SSD's element order
TRAJECTORY_FMU = "rnsfmu_trajectory"


def fmu_identifiers(controller_kind: str) -> dict[str, str]:
    """component -> FMU model identifier (the file ``<id>.fmu`` in the FMU folder)."""
    return {"trajectory": TRAJECTORY_FMU, "controller": f"rnsfmu_{controller_kind}_controller",
            "plant": "rnsfmu_plant"}


def connections(n: int, axes=("x", "z")) -> list[tuple[str, str, str, str]]:
    """The study's connections (start element, start connector, end element, end connector): the FMUs' wiring
    (``fmu.wiring.planar_connections``, which their documentation describes too)."""
    return planar_connections(n, axes)


def parameter_values(scenario) -> dict[str, dict[str, float]]:
    """component -> {FMU parameter name: value}, all from the resolved scenario."""
    v = scenario.fmu_values()
    # No start values for the controller's inputs: they come from the connections (FMI/SSP importers need not
    # honour start values of inputs), and the law is finite at any input, the stretched arm theta = 0 included
    # (damped inverses, controller/laws.py).
    return {"trajectory": v["reference"], "controller": v["controller"], "plant": v["plant"]}


def find_fmus(s, fmu_dir, identifiers: dict[str, str] | None = None, hint: str | None = None) -> dict[str, Path]:
    """component -> the FMU file of ``identifiers`` (default: ``fmu_identifiers``) in ``fmu_dir``; ``SSPError``
    (ending in ``hint``, by default the build command) for a missing one."""
    fmu_dir = Path(fmu_dir)
    fmus = {}
    for comp, mid in (identifiers or fmu_identifiers(s.controller)).items():
        f = fmu_dir / f"{mid}.fmu"
        if not f.is_file():
            raise SSPError(f"{f}: no such FMU (the {comp} of scenario {s.name!r}); "
                           + (hint or f"build them with `rnsfmu build --out {fmu_dir.parent}`"))
        fmus[comp] = f
    return fmus


def pack(s, fmus: dict[str, Path], conns, out_dir) -> Path:
    """``<out_dir>/<scenario name>.ssp`` of the resolved scenario ``s``: ``fmus`` connected by ``conns``, the
    parameter sets of ``parameter_values``, the scenario's stop time and sampling period."""
    return sspxml.pack_fmus(Path(out_dir) / f"{s.name}.ssp", s.name, fmus, parameter_values(s), conns,
                            s.description or s.name, 0.0, s.stop_time, s.sampling_period)


def build_ssp(scenario, fmu_dir, out_dir, **overrides) -> Path:
    """Pack ``<out_dir>/<scenario name>.ssp`` for ``scenario`` (a name for ``load_scenario`` or a Scenario)."""
    s = load_scenario(scenario, **overrides) if isinstance(scenario, str) else scenario
    axes = ["xyz"[i] for i in plant_system(s.arm).desc.plane]
    return pack(s, find_fmus(s, fmu_dir), connections(len(s.theta0), axes), out_dir)


# --------------------------------------------------------------------------- recorded signals -> Table

def table(raw, arm: str = "paper3r"):
    """The reference simulation's Table from a run's signals.

    ``raw``: an object with ``time`` (rows,), ``columns`` ('component.variable') and ``data``
    (rows, columns) holding, per sample t_k, every output at t_k (the controller's computed from
    its inputs at t_k) and every input as set at t_k (so ``plant.tau[k]`` is the torque applied
    over [t_k, t_{k+1}]), plus ``parameters`` {component: {name: value}} as applied.
    The null-space norms are computed from theta, theta_dot with the plant's arm parameters,
    exactly as ``rnsfmu.families.planar.study`` does.
    """
    ps = plant_system(arm)
    n, axes = ps.n, ["xyz"[i] for i in ps.desc.plane]
    idx = {c: i for i, c in enumerate(raw.columns)}

    def col(name):
        if name not in idx:
            raise SSPError(f"the run recorded no signal {name!r} (recorded: {', '.join(raw.columns)})")
        return raw.data[:, idx[name]]

    source = {"t": None}
    for q in ("theta", "theta_dot"):
        source.update({f"{q}[{k}]": f"plant.{q}[{k}]" for k in range(1, n + 1)})
    source.update({f"ee_{a}": f"plant.ee_{a}" for a in axes})
    source["f_normal"] = "plant.f_normal"
    source.update({f"base_force_{a}": f"plant.base_force_{a}" for a in axes})
    source.update({f"tau[{k}]": f"plant.tau[{k}]" for k in range(1, n + 1)})
    source.update({f"tau_cmd[{k}]": f"controller.tau[{k}]" for k in range(1, n + 1)})
    for d in ("cond_mobility", "cond_coupling", "kinetic_energy", "x", "v", "force_error"):
        source[d] = f"controller.{d}"
    source.update({f"F_B_{a}": f"controller.F_B_{a}" for a in axes})
    source.update({r: f"trajectory.{r}" for r in ("x_des", "v_des", "a_des", "f_des")})
    columns = record_columns(n, axes)
    data = np.full((len(raw.time), len(columns)), np.nan)
    for j, c in enumerate(columns):
        if c == "t":
            data[:, j] = raw.time
        elif c in source:
            data[:, j] = col(source[c])
    if len(raw.time) == 0:                   # a run that failed before its first row
        return Table(columns, data)
    th = np.stack([col(f"plant.theta[{k}]") for k in range(1, n + 1)])
    thd = np.stack([col(f"plant.theta_dot[{k}]") for k in range(1, n + 1)])
    pp = raw.parameters["plant"]
    p = np.array([pp[name] for name in ps.arm.layout.names])
    m = th.shape[1]
    nJ, nA, nM = nullspace_function(arm).map(m)(th, thd, np.tile(p[:, None], (1, m)))
    data[:, columns.index("qd_norm")] = np.linalg.norm(thd, axis=0)
    data[:, columns.index("nullspace_J")] = np.asarray(nJ).ravel()
    data[:, columns.index("nullspace_MAl")] = np.asarray(nA).ravel()
    data[:, columns.index("nullspace_JM")] = np.asarray(nM).ravel()
    missing = [c for j, c in enumerate(columns) if np.isnan(data[:, j]).all()]
    if missing:
        raise SSPError(f"columns left empty: {missing}")
    return Table(columns, data)
