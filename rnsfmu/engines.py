"""The engines of ``rnsfmu run``: a scenario (planar or spatial) or an ``.ssp`` file -> the study's Table.

* ``reference``: the reference simulation (``rnsfmu.refsim`` planar, ``rnsfmu.spatial_study`` spatial);
* ``fmpy``: the scenario's ``.ssp`` (its FMUs built first, content-hash cached) on the project's fmpy runner,
  Gauss-Seidel, or Jacobi with the one-sample delay;
* ``libcosim``: the same ``.ssp`` on libcosim (always Jacobi).

The generic SSP layer (``rnsfmu.ssp``: archives, runners) knows no scenario; this module turns a scenario
into an archive (``planar_system`` for the planar system, ``spatial_system`` for the spatial one) and a run's
signals back into the study's Table and figures.
"""
from __future__ import annotations

from pathlib import Path

DEFAULT_BUILD = Path("build")


def _is_ssp(x) -> bool:
    return isinstance(x, (str, Path)) and str(x).endswith(".ssp")


def build_fmus(scenario, fmu_dir, progress=None) -> Path:
    """Build (or reuse) the FMUs the scenario's system needs into ``fmu_dir``."""
    fmu_dir = Path(fmu_dir)
    if scenario.family == "spatial":
        from .fmu.spatial_models import build_arm
        from .plant.arms import arm_description, resolve_arm
        arm = resolve_arm(scenario.settings.get("arm", scenario.arm))       # a URDF arm: its table
        build_arm(arm_description(arm), fmu_dir, name=arm, progress=progress)
    else:
        from .fmu.models import build_all
        build_all(fmu_dir, progress=progress)
    return fmu_dir


def pack(scenario, fmu_dir, out_dir) -> Path:
    """``out_dir/<scenario>.ssp`` of a resolved scenario, from the FMUs in ``fmu_dir``."""
    if scenario.family == "spatial":
        from .spatial_system import build_spatial_ssp
        return build_spatial_ssp(scenario, fmu_dir, out_dir)
    from .planar_system import build_ssp
    return build_ssp(scenario, fmu_dir, out_dir)


def ssp_path(scenario_or_path, out_dir=None, fmu_dir=None) -> Path:
    """An .ssp path as it is; a scenario packed (FMUs built into ``fmu_dir``, default build/fmus) into out_dir/ssp."""
    if _is_ssp(scenario_or_path):
        return Path(scenario_or_path)
    fmu_dir = Path(fmu_dir) if fmu_dir is not None else DEFAULT_BUILD / "fmus"
    build_fmus(scenario_or_path, fmu_dir)
    root = Path(out_dir) if out_dir is not None else DEFAULT_BUILD
    return pack(scenario_or_path, fmu_dir, root / "ssp")


def to_table(raw, scenario=None):
    """The study's Table of a run's signals; the system (planar or spatial) is read off the signals."""
    spatial = any(c.startswith("path.") for c in raw.columns)
    if spatial:
        from .spatial_system import table
        arm = scenario.arm if scenario is not None else _arm_of(raw)
        return table(raw, arm)
    from .planar_system import table
    return table(raw)


def _arm_of(raw) -> str:
    """The arm of a spatial run, from its plant FMU's model identifier (rnsfmu_<arm>_plant)."""
    mid = raw.models.get("plant", "")
    if not (mid.startswith("rnsfmu_") and mid.endswith("_plant")):
        from .ssp import SSPError
        raise SSPError(f"the plant FMU {mid!r} is not an rnsfmu arm plant (rnsfmu_<arm>_plant)")
    return mid[len("rnsfmu_"):-len("_plant")]


def file_scenario(raw):
    """What the figures need of a scenario, read off a spatial run of an .ssp file (its parameters)."""
    from types import SimpleNamespace
    import numpy as np
    from .controller.path import N_SEGMENTS, path_parameters
    arm = _arm_of(raw)
    plant, path = raw.parameters["plant"], raw.parameters["path"]
    n = sum(1 for k in plant if k.startswith("theta0["))
    names = [p.name for p in path_parameters(N_SEGMENTS)]
    return SimpleNamespace(arm=arm, family="spatial", theta0=np.array([plant[f"theta0[{k}]"] for k in range(1, n + 1)]),
                           trajectory_names=names, w=np.array([path[k] for k in names]), n_segments=N_SEGMENTS,
                           stop_time=float(raw.time[-1]), controller=None)


def run_ssp(scenario_or_path, algorithm="gauss-seidel", step=None, stop=None, progress=False, out_dir=None,
            fmu_dir=None):
    """Run on fmpy; the study's Table (``.raw``: the signals)."""
    from .progress import Progress
    from .ssp import simulate
    bar = (lambda total, label: Progress(total, label=label)) if progress else None
    raw = simulate(ssp_path(scenario_or_path, out_dir, fmu_dir), algorithm=algorithm, step=step, stop=stop,
                   progress=bar)
    t = to_table(raw, None if _is_ssp(scenario_or_path) else scenario_or_path)
    t.raw = raw
    return t


def run_ssp_libcosim(scenario_or_path, step=None, stop=None, progress=False, out_dir=None, fmu_dir=None):
    """Run on libcosim (Jacobi); the same Table."""
    from .ssp.cosim import simulate_libcosim
    raw = simulate_libcosim(ssp_path(scenario_or_path, out_dir, fmu_dir), step=step, stop=stop, progress=progress)
    t = to_table(raw, None if _is_ssp(scenario_or_path) else scenario_or_path)
    t.raw = raw
    return t


def run_fmpy(scenario_or_path, out_dir=None, delay=None, progress=False, fmu_dir=None, **opts):
    """Engine ``fmpy``: Gauss-Seidel, or Jacobi with ``delay=True`` (or the scenario's ``delay``)."""
    delay = getattr(scenario_or_path, "delay", False) if delay is None else delay
    return run_ssp(scenario_or_path, "jacobi" if delay else "gauss-seidel", progress=progress, out_dir=out_dir,
                   fmu_dir=fmu_dir, **opts)


def run_libcosim(scenario_or_path, out_dir=None, delay=None, progress=False, fmu_dir=None, **opts):
    """Engine ``libcosim``: always Jacobi (the one-sample delay); refuses ``delay=False`` explicitly given."""
    from .ssp import SSPError
    if delay is False:
        raise SSPError("libcosim steps its components in parallel (Jacobi): it has the one-sample delay; "
                       "run with --delay (or use --engine fmpy for Gauss-Seidel)")
    return run_ssp_libcosim(scenario_or_path, progress=progress, out_dir=out_dir, fmu_dir=fmu_dir, **opts)


def run_reference(scenario, out_dir=None, delay=None, progress=True):
    """Engine ``reference``: the reference simulation (no FMUs)."""
    del out_dir
    if scenario.family == "spatial":
        from .spatial_study import simulate
    else:
        from .refsim import simulate
    return simulate(scenario, delay=delay, progress=progress)


def metrics(table, scenario=None) -> dict[str, float]:
    """The figures of a run (the scenario's family; a planar table without a scenario: the planar figures)."""
    if scenario is not None and scenario.family == "spatial":
        from .spatial_study import compute_metrics
        return compute_metrics(table, scenario)
    from .metrics import compute_metrics
    if scenario is None:
        return compute_metrics(table)
    return compute_metrics(table, kind=scenario.controller, half_cycle_time=scenario.half_cycle_time)
