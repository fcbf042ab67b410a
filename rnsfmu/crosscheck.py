"""Reference results in the FMI cross-check layout (``rnsfmu crosscheck --out DIR``), so a user can check an import.

For one scenario (study1-rns by default) the system runs through its .ssp (the fmpy runner, Gauss-Seidel); then
each FMU of it runs on its own, as an importer runs an FMU alone, with the inputs it saw in the system run:

    DIR/fmus/2.0/cs/<platform>/rnsfmu/<version>/<model identifier>/
        <id>.fmu          the FMU that ran
        <id>_in.csv       its inputs over time (first column "time"; none for an FMU without inputs)
        <id>_ref.csv      its outputs over time (fmpy.simulate_fmu, fixed step = the sampling period)
        <id>_ref.opt      StartTime, StopTime, StepSize, RelTol
        ReadMe.md         what it is, how it was made, what the columns mean

The FMUs run with their default start values (the cross-check layout has no parameter file), so the scenario's
values must be the FMUs' defaults; ``crosscheck`` refuses a scenario whose values differ (name and values in the
error). ``<id>_ref.csv`` is what ``fmpy.simulate_fmu(fmu, input=<id>_in.csv, ...)`` gives: the inputs of time t are
set before the step from t to t + h and the outputs are read after it. For the plant that is the system run's
plant signal itself; for a controller (direct feedthrough, no state) row t + h holds the law at the inputs of t,
the system run's torque one row earlier (ReadMe.md says so; ``tests/test_crosscheck.py`` checks both).
"""
from __future__ import annotations

import datetime
import math
import shutil
import tempfile
from pathlib import Path

import numpy as np
from fmpy import read_model_description, simulate_fmu
from fmpy.util import write_csv

from .engines import pack
from .scenarios import ScenarioError
from .ssp import simulate

REL_TOL = 1e-6          # the cross-check's RelTol entry (fixed-step CS: the FMUs' own integrator is fixed-step)
COMPARE_TOL = 1e-12     # how close an FMU's default must be to the scenario's value (relative)


class CrossCheckError(ScenarioError):
    """A scenario that the cross-check layout cannot express (values other than the FMUs' defaults)."""


def _defaults(md) -> dict:
    out = {}
    for v in md.modelVariables:
        if v.causality == "parameter" and v.start is not None:
            try:
                out[v.name] = float(str(v.start).lower() == "true") if v.type == "Boolean" else float(v.start)
            except ValueError:
                pass
    return out


def _differences(defaults: dict, applied: dict) -> list[str]:
    bad = []
    for name, value in applied.items():
        d = defaults.get(name)
        if d is None or not math.isfinite(value):
            continue
        if abs(value - d) > COMPARE_TOL * max(1.0, abs(d)):
            bad.append(f"{name} = {value!r} (FMU default {d!r})")
    return bad


def _readme(mid: str, md, scenario, inputs: list[str], outputs: list[str], h: float, stop: float, version: str,
            platform: str) -> str:
    kind = ("a controller: direct feedthrough, no state" if mid.endswith("_controller") else
            "the plant: outputs from its state, torque held over each step" if mid.endswith("_plant") else
            "a reference generator: outputs from time alone")
    lines = [
        f"# {mid}: reference results",
        "",
        f"{md.description}",
        "",
        f"- Made by rnsfmu {version} (`rnsfmu crosscheck --scenario {scenario.name}`) on {platform}, "
        f"{datetime.datetime.now(datetime.timezone.utc).strftime('%Y-%m-%d')}; FMI 2.0 co-simulation, GUID "
        f"{md.guid}.",
        f"- The system run: scenario `{scenario.name}` ({scenario.description}) through its .ssp, fmpy, "
        f"Gauss-Seidel, step {h:g} s, 0 .. {stop:g} s. This FMU is {kind}.",
        f"- `{mid}_in.csv`: " + (f"the inputs it saw in that run ({', '.join(inputs)})." if inputs else
                                 "none (the FMU has no inputs)."),
        f"- `{mid}_ref.csv`: its outputs ({len(outputs)} columns) when run alone with the default start values and "
        f"those inputs by fmpy.simulate_fmu, fixed step {h:g} s: the inputs of time t are set before the step from "
        "t to t + h and the outputs are read after it.",
    ]
    if mid.endswith("_controller"):
        lines.append("- So for this direct-feedthrough controller, row t + h of the reference holds the law evaluated "
                     "at the inputs of row t (the system run's torque at t). Row 0 holds it at the inputs of t = 0 "
                     "(set during initialization).")
    lines += ["- `_ref.opt`: start and stop time, step size, relative tolerance (unused by a fixed-step CS run).", ""]
    return "\n".join(lines)


def crosscheck(scenario, out_dir, fmu_dir, version: str, platform: str = "linux64",
               progress: bool = False) -> list[Path]:
    """Write the cross-check folders of every FMU of ``scenario`` (a resolved Scenario) into ``out_dir``."""
    out_dir = Path(out_dir)
    # the system's archive goes to a fresh temporary folder of its own: never a folder of the user's (DIR/.work
    # may be theirs, or a link to elsewhere)
    with tempfile.TemporaryDirectory(prefix="rnsfmu-crosscheck-") as work:
        raw = simulate(pack(scenario, fmu_dir, Path(work)), progress=None)
    h, stop = float(scenario.sampling_period), float(raw.time[-1])
    cols = {c: raw.data[:, j] for j, c in enumerate(raw.columns)}
    folders = []
    for comp, mid in raw.models.items():
        fmu = Path(fmu_dir) / f"{mid}.fmu"
        md = read_model_description(str(fmu))
        bad = _differences(_defaults(md), raw.parameters.get(comp, {}))
        if bad:
            raise CrossCheckError(f"scenario {scenario.name!r}: component {comp!r} ({mid}) runs with values other "
                                  f"than its FMU's defaults, which the cross-check layout cannot carry: "
                                  f"{'; '.join(bad[:5])}")
        inputs = [v.name for v in md.modelVariables if v.causality == "input"]
        outputs = [v.name for v in md.modelVariables if v.causality == "output"]
        folder = out_dir / "fmus" / "2.0" / "cs" / platform / "rnsfmu" / version / mid
        if folder.exists():
            shutil.rmtree(folder)
        folder.mkdir(parents=True)
        shutil.copy(fmu, folder / f"{mid}.fmu")
        signal = None
        if inputs:
            dtype = [("time", np.float64)] + [(n, np.float64) for n in inputs]
            signal = np.array(list(zip(raw.time, *[cols[f"{comp}.{n}"] for n in inputs])), dtype=dtype)
            write_csv(folder / f"{mid}_in.csv", signal)
        res = simulate_fmu(str(fmu), start_time=0.0, stop_time=stop, step_size=h, output_interval=h,
                           input=signal, output=outputs, fmi_type="CoSimulation")
        write_csv(folder / f"{mid}_ref.csv", res, columns=outputs)
        (folder / f"{mid}_ref.opt").write_text(f"StartTime, 0.0\nStopTime, {stop!r}\nStepSize, {h!r}\n"
                                               f"RelTol, {REL_TOL!r}\n")
        (folder / "ReadMe.md").write_text(_readme(mid, md, scenario, inputs, outputs, h, stop, version, platform))
        folders.append(folder)
    return folders
