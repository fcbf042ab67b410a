"""The flexible-base study's system (issue 13): trajectory -> controller <-> plant on the flexible base, as SSP.

``planar_system``'s connections, with the controller's ``base_force_*`` fed from the plant's
``spring_force_*`` (the measured force of the world on the base, F_B) and the base's position and velocity
``base_*``, ``base_v_*`` -> the controller's inputs of the same names. FMUs: ``rnsfmu_flex_plant``,
``rnsfmu_<kind>_flex_controller``, ``rnsfmu_trajectory`` (``fmu_src/flex_models.py``). ``table(raw)`` is
``planar_system.table`` plus ``study.FLEX_COLUMNS``.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..planar import system as planar_system
from ...metrics import Table
from ...ssp.sspxml import SSPError
from .study import FLEX_COLUMNS, FLEX_CONTROLLER_FMU, FLEX_PLANT_FMU

AXES = ("x", "z")


def fmu_identifiers(kind: str) -> dict[str, str]:
    return {"trajectory": planar_system.TRAJECTORY_FMU, "controller": FLEX_CONTROLLER_FMU[kind],
            "plant": FLEX_PLANT_FMU}


def connections(n: int) -> list[tuple[str, str, str, str]]:
    c = [x for x in planar_system.connections(n, AXES) if not x[1].startswith("base_force_")]
    c += [("plant", f"spring_force_{a}", "controller", f"base_force_{a}") for a in AXES]
    c += [("plant", f"{q}_{a}", "controller", f"{q}_{a}") for q in ("base", "base_v") for a in AXES]
    return c


def build_flex_ssp(s, fmu_dir, out_dir) -> Path:
    """Pack ``<out_dir>/<scenario name>.ssp`` for the resolved flex scenario ``s``."""
    fmus = planar_system.find_fmus(s, fmu_dir, fmu_identifiers(s.controller),
                               f"run `rnsfmu run {s.name}` with an FMU engine to build it")
    return planar_system.pack(s, fmus, connections(len(s.theta0)), out_dir)


def is_flex(raw) -> bool:
    return "plant.spring_force_x" in raw.columns


def table(raw):
    """The flex reference simulation's Table (``study.flex_columns``) from a run's signals."""
    base = planar_system.table(raw)
    idx = {c: i for i, c in enumerate(raw.columns)}
    source = {"base_x": "plant.base_x", "base_z": "plant.base_z", "base_v_x": "plant.base_v_x",
              "base_v_z": "plant.base_v_z", "spring_force_x": "plant.spring_force_x",
              "spring_force_z": "plant.spring_force_z", "base_energy": "plant.base_energy",
              "f_contact_x": "plant.f_contact_x", "f_contact_z": "plant.f_contact_z"}
    extra = []
    for c in FLEX_COLUMNS:
        if source[c] not in idx:
            raise SSPError(f"the run recorded no signal {source[c]!r}")
        extra.append(raw.data[:, idx[source[c]]])
    data = np.column_stack([base.data] + extra) if len(raw.time) else np.zeros((0, len(base.columns) + len(extra)))
    return Table(base.columns + FLEX_COLUMNS, data)
