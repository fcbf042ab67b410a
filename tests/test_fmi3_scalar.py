"""The FMI 3.0 FMUs with scalar variables (``rnsfmu build --fmi 3 --scalar``; issue 23 item 3).

Several FMI 3 importers take no array variables, and fmpy's ``simulate_fmu`` refuses an input signal for an
FMU whose inputs mix arrays and scalars (``ValueError: all input arrays must have the same shape``). The
scalar variant has every variable a scalar under its FMI 2.0 name (``theta[1]`` ...), the model identifier
``<id>_scalar`` (own binary, archive, C symbols and instantiation token), and is otherwise the FMI 3.0 FMU:

* it is valid for fmpy's FMI 3 schema and checks, has no ``<Dimension>``, the FMI 2.0 names in the FMI 2.0
  order after ``time``, and lives beside the array variant in one build folder;
* fmpy's ``simulate_fmu`` runs the planar plant and the RNS controller with a structured input signal for
  some of their inputs (the others at their start values) and gives the FMI 2.0 FMU's results under the same
  signal, bit for bit (the array variant refuses the same signal, or ignores it: what the variant is for);
* study1-rns through the scalar FMUs (test_fmi3's Gauss-Seidel master) equals the FMI 2.0 run to 1e-12;
* a step to a non-finite time is refused as in the array variant (test_fmi3).
"""
from __future__ import annotations

import zipfile
from pathlib import Path

import numpy as np
import pytest

from test_fmi3 import FMU3_DIR, IDS, ROOT, Comp, run_fmi3

fmpy = pytest.importorskip("fmpy")
pytestmark = pytest.mark.slow     # builds FMI 3.0 scalar FMUs


class _Scalar(dict):
    """spec model identifier -> the scalar variant's .fmu (build/fmus3/<id>_scalar.fmu), built on first use
    (unless up to date): the tests of the default run need the plant, RNS-C and the trajectory only."""

    def __missing__(self, mid):
        from rnsfmu.fmu.builder import build_fmu
        from rnsfmu.fmu.models import all_specs
        spec = next(s for s in all_specs() if s.model_identifier == mid)
        self[mid] = build_fmu(spec, FMU3_DIR, fmi_version=3, scalar=True)
        return self[mid]


@pytest.fixture(scope="session")
def fmus3s() -> dict:
    return _Scalar()


def test_scalar_description(fmus, fmus3s):
    from fmpy.validation import validate_fmu
    from rnsfmu.fmu.builder import SCALAR_SUFFIX
    for mid in ("rnsfmu_plant", "rnsfmu_rns_controller", "rnsfmu_trajectory"):
        f3 = fmus3s[mid]
        assert f3 == FMU3_DIR / f"{mid}{SCALAR_SUFFIX}.fmu"
        assert validate_fmu(str(f3)) == [], mid
        md3 = fmpy.read_model_description(str(f3), validate=True)
        md2 = fmpy.read_model_description(str(fmus[mid]))
        assert md3.fmiVersion == "3.0" and md3.coSimulation.modelIdentifier == mid + SCALAR_SUFFIX
        assert all(not v.dimensions for v in md3.modelVariables)
        v3 = [(v.name, v.causality) for v in md3.modelVariables[1:] if not v.name.startswith("der(")]
        v2 = [(v.name, v.causality) for v in md2.modelVariables if not v.name.startswith("der(")]
        assert v3 == v2, mid
        starts2 = {v.name: v.start for v in md2.modelVariables if v.start is not None}
        for v in md3.modelVariables[1:]:
            if v.name in starts2 and v.type == "Float64":
                assert float(v.start) == float(starts2[v.name]), v.name
        with zipfile.ZipFile(f3) as z:
            assert f"binaries/x86_64-linux/{mid}{SCALAR_SUFFIX}.so" in z.namelist()
    md = fmpy.read_model_description(str(fmus3s["rnsfmu_plant"]))
    names = {v.name for v in md.modelVariables}
    assert {"theta[1]", "tau[3]", "der(theta_dot[2])"} <= names and "theta" not in names
    # both variants in one folder, different tokens
    arr = fmpy.read_model_description(str(FMU3_DIR / "rnsfmu_plant.fmu")) \
        if (FMU3_DIR / "rnsfmu_plant.fmu").is_file() else None
    if arr is not None:
        assert arr.guid != md.guid


def _signal(names: list[str], t: np.ndarray, values) -> np.ndarray:
    sig = np.zeros(len(t), dtype=[("time", np.float64)] + [(n, np.float64) for n in names])
    sig["time"] = t
    for n, v in zip(names, values):
        sig[n] = v
    return sig


CASES = {
    # the plant: tau[1] and tau[3] from the signal, tau[2] at its start value
    "rnsfmu_plant": (["tau[1]", "tau[3]"], lambda t: [2.0 * np.sin(3 * t), -0.5 + 0.2 * t]),
    # the controller: some measured angles and the force from the signal, the rest at their start values
    "rnsfmu_rns_controller": (["theta[2]", "theta_dot[1]", "f_meas"],
                              lambda t: [1.0471975511965976 + 0.05 * np.sin(2 * t), 0.1 * np.cos(t),
                                         10.0 * (1 - np.exp(-t))]),
}


@pytest.mark.parametrize("mid", list(CASES))
def test_simulate_fmu_with_mixed_inputs_equals_fmi2(fmus, fmus3s, mid, record):
    names, values = CASES[mid]
    t = np.linspace(0.0, 1.0, 11)
    sig = _signal(names, t, values(t))
    kw = dict(stop_time=1.0, output_interval=0.01, input=sig)
    r2 = fmpy.simulate_fmu(str(fmus[mid]), **kw)
    r3 = fmpy.simulate_fmu(str(fmus3s[mid]), **kw)
    assert r2.dtype.names == r3.dtype.names and len(r2) == len(r3) == 101
    for name in r2.dtype.names:
        assert np.array_equal(r2[name], r3[name]), name
    moving = [n for n in r3.dtype.names[1:] if np.ptp(r3[n]) > 1e-3]
    record(f"scalar FMI 3.0 vs FMI 2.0 under simulate_fmu, {mid}", {"outputs": len(r3.dtype.names) - 1,
                                                                     "moving": len(moving)})
    assert moving          # the signal drives it: the comparison is not of constants
    # the array variant cannot take the same signal in fmpy: it refuses it (inputs mixing arrays and scalars:
    # ValueError) or ignores it ("missing input for variable tau": the inputs stay at their start values)
    arr = FMU3_DIR / f"{mid}.fmu"
    if arr.is_file():
        try:
            ra = fmpy.simulate_fmu(str(arr), **kw)
        except ValueError:
            pass
        else:
            common = [n for n in r2.dtype.names[1:] if n in ra.dtype.names]
            assert common and any(not np.array_equal(ra[n], r2[n]) for n in common)


def test_study_through_scalar_fmus_equals_fmi2(fmus, fmus3s, tmp_path, record):
    from rnsfmu.engines import run_ssp
    from rnsfmu.scenarios import load_scenario
    raw = run_ssp(load_scenario("study1-rns")).raw
    got = run_fmi3(fmus3s, tmp_path, "study1-rns")
    idx = {c: i for i, c in enumerate(raw.columns)}
    assert set(got) == set(raw.columns)
    worst = max(float(np.max(np.abs(x - raw.data[:, idx[c]]))) for c, x in got.items())
    record("scalar FMI 3.0 vs FMI 2.0, study1-rns", {"max abs difference": worst})
    assert worst <= 1e-12 and np.ptp(got["plant.theta[1]"]) > 1e-2


def test_scalar_step_to_non_finite_time_refused(fmus3s, tmp_path):
    from fmpy.fmi1 import FMICallException
    c = Comp(fmus3s["rnsfmu_trajectory"], "t", tmp_path)
    try:
        c.fmu.enterInitializationMode(startTime=0.0)
        c.fmu.exitInitializationMode()
        c.fmu.doStep(0.0, 1e308)
        with pytest.raises(FMICallException):
            c.fmu.doStep(1e308, 1e308)
        assert "is not a finite time after" in c.log.text()
        assert c.fmu.getFloat64([0]) == [1e308]
    finally:
        c.free()


@pytest.mark.slow
def test_cli_build_scalar():
    """`rnsfmu build --fmi 3 --scalar` names the scalar FMUs (up to date: none rebuilt); --scalar alone: exit 2."""
    import subprocess
    import sys
    exe = Path(sys.executable).parent / "rnsfmu"
    r = subprocess.run([str(exe), "build", "--fmi", "3", "--scalar", "--platforms", "linux64"],
                       capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    assert sorted(Path(x).name for x in r.stdout.split()) == sorted(f"{m}_scalar.fmu" for m in IDS)
    bad = subprocess.run([str(exe), "build", "--scalar"], capture_output=True, text=True, cwd=ROOT)
    assert bad.returncode == 2 and "--scalar needs --fmi 3" in bad.stderr, bad.stderr
    assert len(bad.stderr.strip().splitlines()) == 1
