"""Other importers on the Panda study (issue 10 item 2): fmpy's own simulate_ssp and an fmu-manipulation-toolbox
container start every connected input at 0, so the controller first sees theta = 0 (the Panda stretched straight
up, a singular configuration). With the damped laws both run the study to the end.

Short runs (1.5 s) of panda-rns and panda-os-posture keep the file fast; the planar study's counterparts are in
tests/test_singular.py.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from helpers import container_fmu, explicit_parameter_set, simulate_in_child
from rnsfmu import engines
from rnsfmu.families.spatial import study as spatial_study
from rnsfmu.scenarios import load_scenario
from rnsfmu.families.spatial.system import fmu_identifiers, parameter_values

ROOT = Path(__file__).resolve().parents[1]
FMU_DIR = ROOT / "build" / "fmus"
NAMES = ["panda-rns", "panda-os-posture"]
STOP = 1.5
pytestmark = pytest.mark.slow     # builds the Panda's FMUs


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
    s = load_scenario(name, stop_time=STOP)
    path = panda_ssp[name]
    res = simulate_ssp(str(path), stop_time=s.stop_time, step_size=s.sampling_period,
                       parameter_set=explicit_parameter_set(path))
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


def test_fmu_container_runs_the_panda_study(panda_ssp, tmp_path):
    """The container initialises the controller with its linked inputs at 0 (theta = 0), then propagates the
    plant's outputs and steps Jacobi: it runs to the end and equals our Jacobi reference."""
    name = "panda-rns"
    s = load_scenario(name, stop_time=STOP)
    fmu = container_fmu(panda_ssp[name], tmp_path, s.sampling_period, fmu_identifiers(s), parameter_values(s))
    res = simulate_in_child(fmu, s.stop_time, s.sampling_period, tmp_path / "result.npy")
    assert len(res) == s.n_samples + 1 and all(np.all(np.isfinite(res[c])) for c in res.dtype.names)
    th = np.stack([res[f"rnsfmu_panda_plant.theta[{k}]"] for k in range(1, 8)], 1)
    ref = spatial_study.simulate(s, delay=True, progress=False)
    assert np.abs(th - ref.group("theta")).max() < 1e-9
