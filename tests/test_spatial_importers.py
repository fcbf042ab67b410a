"""Other importers on the Panda study (issue 10 item 2): fmpy's own simulate_ssp and an fmu-manipulation-toolbox
container start every connected input at 0, so the controller first sees theta = 0 (the Panda stretched straight
up, a singular configuration). With the damped laws both run the study to the end.

Short runs (1.5 s) of panda-rns and panda-os-posture keep the file fast; the planar study's counterparts are in
tests/test_singular.py.
"""
from __future__ import annotations

import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest

from rnsfmu import engines, spatial_study
from rnsfmu.scenarios import load_scenario
from rnsfmu.spatial_system import fmu_identifiers, parameter_values
from rnsfmu.ssp import runner

ROOT = Path(__file__).resolve().parents[1]
FMU_DIR = ROOT / "build" / "fmus"
NAMES = ["panda-rns", "panda-os-posture"]
STOP = 1.5


@pytest.fixture(scope="module")
def panda_ssp(tmp_path_factory):
    out = tmp_path_factory.mktemp("panda_ssp")
    return {n: engines.pack(load_scenario(n, stop_time=STOP), engines.build_fmus(load_scenario(n), FMU_DIR), out)
            for n in NAMES}


@pytest.mark.parametrize("name", NAMES)
def test_fmpy_simulate_ssp_runs_the_panda_study(panda_ssp, name, record):
    """simulate_ssp ignores the .ssv bindings (passed here as a parameter set 'component.parameter'), starts every
    connector at 0 and steps Jacobi without propagating the initial outputs: row 0's controller output is the
    damped law at theta = 0. The run goes to the end; after the start-up kick the TCP follows our Jacobi reference."""
    from fmpy.ssp.simulation import simulate_ssp
    from fmpy.ssp.ssd import Parameter, ParameterSet
    s = load_scenario(name, stop_time=STOP)
    path = panda_ssp[name]
    with tempfile.TemporaryDirectory() as tmp:
        info = runner.load(path, tmp)
    ps = ParameterSet(name="explicit")
    for comp in info.components:
        for b in comp.parameters:
            ps.parameters.append(Parameter(name=f"{comp.name}.{b.name}", type=b.type, value=b.value))
    res = simulate_ssp(str(path), stop_time=s.stop_time, step_size=s.sampling_period, parameter_set=ps)
    # fmpy accumulates time in floating point: 1500 or 1501 rows; row k holds the plant's outputs at t_k + h
    assert len(res) in (s.n_samples, s.n_samples + 1) and res["time"][-1] >= s.stop_time - 1.5 * s.sampling_period
    assert all(np.all(np.isfinite(res[c])) for c in res.dtype.names)
    flag = res["controller.damping_active"]
    assert flag[0] == 1.0 and not flag[1:].any()          # only the first evaluation saw the stretched arm
    ref = spatial_study.simulate(s, delay=True, progress=False)
    k = np.minimum(np.round(res["time"] / s.sampling_period).astype(int) + 1, s.n_samples)
    ee = np.stack([res[f"plant.ee_{a}"] - ref[f"ee_{a}"][k] for a in "xyz"], 1)
    err = np.linalg.norm(ee, axis=1)
    record(f"simulate_ssp {name}", {"max |TCP - Jacobi ref|": err.max(), "at the end": err[-1]})
    assert err[-1] < 1e-3


def _container(ssp: Path, work: Path, s) -> Path:
    """The container FMU (fmu-manipulation-toolbox) of the .ssp; it reads no .ssv, so the parameter sets become
    start values of the embedded FMUs."""
    from fmpy import read_model_description
    from fmu_manipulation_toolbox.assembly import Assembly
    shutil.copy(ssp, work / ssp.name)
    asm = Assembly(Path(ssp.name), fmu_directory=work, default_step_size=s.sampling_period)
    by_id = {Path(f).stem: f for f in asm.root.fmu_names_list}
    ids = fmu_identifiers(s)
    for comp, vals in parameter_values(s).items():
        types = {v.name: v.type for v in read_model_description(
            str(work / ssp.with_suffix(".dir").name / f"{ids[comp]}.fmu")).modelVariables}
        for k, v in vals.items():
            text = {"Real": repr(float(v)), "Integer": str(int(round(v))), "Boolean": "true" if v else "false"}
            asm.root.add_start_value(by_id[ids[comp]], k, text[types[k]])
    asm.make_fmu()
    return work / ssp.with_suffix(".fmu").name


def test_fmu_container_runs_the_panda_study(panda_ssp, tmp_path):
    """The container initialises the controller with its linked inputs at 0 (theta = 0), then propagates the
    plant's outputs and steps Jacobi: it runs to the end and equals our Jacobi reference."""
    name = "panda-rns"
    s = load_scenario(name, stop_time=STOP)
    fmu = _container(panda_ssp[name], tmp_path, s)
    out = tmp_path / "result.npy"
    code = ("import sys, numpy as np; from fmpy import read_model_description, simulate_fmu; "
            "f, T, h, out = sys.argv[1], float(sys.argv[2]), float(sys.argv[3]), sys.argv[4]; "
            "loc = [v.name for v in read_model_description(f).modelVariables if v.causality == 'local']; "
            "np.save(out, simulate_fmu(f, stop_time=T, step_size=h, output_interval=h, output=loc))")
    run = subprocess.run([sys.executable, "-c", code, str(fmu), repr(s.stop_time), repr(s.sampling_period), str(out)],
                         capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr[-2000:]
    res = np.load(out)
    assert len(res) == s.n_samples + 1 and all(np.all(np.isfinite(res[c])) for c in res.dtype.names)
    th = np.stack([res[f"rnsfmu_panda_plant.theta[{k}]"] for k in range(1, 8)], 1)
    ref = spatial_study.simulate(s, delay=True, progress=False)
    assert np.abs(th - ref.group("theta")).max() < 1e-9
