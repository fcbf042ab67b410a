"""Generic FMI 2.0 / 3.0 co-simulation (and Model Exchange) FMU machinery (import name ``rnsfmu.fmu``).

A model contributes an :class:`FmuSpec` (spec.py); :func:`build_fmu` generates the
CasADi C code, the per-FMU ``model_config.h`` for the one shared C wrapper
(the FMI core cosimulation.c under its FMI 2.0 face fmi2Functions.c; ``fmi_version=3``: its FMI 3.0 face
fmi3Functions.c and model_config3.h), ``modelDescription.xml`` (mdesc.py, either version), compiles and zips the FMU.
"""
from .builder import BuildError, build_fmu, compile_sources
from .spec import FmuSpec, Variable

__all__ = ["build_fmu", "compile_sources", "BuildError", "FmuSpec", "Variable"]
