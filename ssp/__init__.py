"""SSP 1.0 system descriptions and two co-simulation engines, generic (import name ``rnsfmu.ssp``).

Nothing here knows a scenario or a study: the study layer (``rnsfmu.families.planar.system``,
``rnsfmu.families.spatial.system``, ``rnsfmu.engines``) describes its systems as the data of :mod:`.sspxml`
and turns the signals the runners record into its tables.

* :mod:`.sspxml`: writing and checking .ssd / .ssv / .ssp (SSP 1.0 XSDs);
* :mod:`.archive`: untrusted archives vetted before anything is written; :func:`read_archive`
  (:mod:`.contents`): what an archive holds (components, the FMUs' model descriptions), vetted, not extracted:
  the one reader of an archive's metadata;
* :mod:`.instance`: one FMU instance on fmpy (the runner's components, the analysis' FMUs);
* :func:`simulate` (:mod:`.runner`, fmpy's FMU2Slave; Gauss-Seidel or Jacobi) and
  :func:`rnsfmu.ssp.cosim.simulate_libcosim` (libcosim via libcosimpy; Jacobi) run an archive and
  return its signals (:class:`RawResult`).
"""
from __future__ import annotations

from .contents import Contents, read_archive
from .runner import ALGORITHMS, RawResult, SSPRunError, simulate
from .sspxml import SSPError

__all__ = ["ALGORITHMS", "Contents", "RawResult", "SSPError", "SSPRunError", "read_archive", "simulate"]
