"""The fmpy runner's stepping loop (``ssp.runner.simulate``: the FMUs' entry points called through raw ctypes, the
connections as index arrays, the rows in blocks) against a plain master written here from the algorithm of the
runner's module docstring on fmpy's own FMU2Slave API (``getReal``/``setReal`` on lists, ``doStep``): every
recorded value bit for bit, Gauss-Seidel and Jacobi, on the planar study, the noisy sensor system with a parameter
set given at run time, the flexible base, a run that fails half-way (its partial rows), and (slow) the Panda with
and without the sensor.

The plain master shares only ``runner.load`` (the archive's checks and the data-flow order) with the runner."""
from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np
import pytest

from rnsfmu.engines import prepare
from rnsfmu.families.planar.system import build_ssp
from rnsfmu.scenarios import load_scenario
from rnsfmu.ssp import SSPRunError, native, runner, sspxml


class _Failed(Exception):
    def __init__(self, k, rows):
        self.k, self.rows = k, rows


def plain_master(path, algorithm, stop=None, parameter_sets=None):
    """(time, columns, rows) of the archive as the runner's docstring describes the run, on fmpy's FMU2Slave;
    ``_Failed(k, rows before k)`` when an FMI call fails at step k."""
    from fmpy.fmi2 import FMU2Slave
    tmp = Path(tempfile.mkdtemp(prefix="plain-master-"))
    info = runner.load(path, tmp, {c: [(f"parameter set of {c}", data)] for c, data in (parameter_sets or {}).items()})
    h, _, n_steps = runner.check_timing(info, None, stop)
    t0 = info.start_time
    comps, fmus = info.components, {}
    outs = {c.name: [v for v in c.model_description.modelVariables if v.causality == "output"] for c in comps}
    ins = {c.name: [v for v in c.model_description.modelVariables if v.causality == "input"] for c in comps}
    ft = {c.name: runner.feedthrough(c.model_description) for c in comps}
    source = {(b, bc): (a, ac) for a, ac, b, bc in info.connections}
    try:
        for c in comps:
            md = c.model_description
            f = FMU2Slave(guid=md.guid, unzipDirectory=str(c.unzipdir), modelIdentifier=md.coSimulation.modelIdentifier,
                          instanceName=c.name)
            f.instantiate()
            f.setupExperiment(startTime=t0)
            for b in c.parameters:
                vr = [c.variables[b.name].valueReference]
                {"Real": lambda: f.setReal(vr, [float(b.value)]), "Integer": lambda: f.setInteger(vr, [int(b.value)]),
                 "Boolean": lambda: f.setBoolean(vr, [bool(b.value)])}[b.type]()
            fmus[c.name] = f
        for c in comps:
            fmus[c.name].enterInitializationMode()
        for c in comps:
            fmus[c.name].exitInitializationMode()
        y, u = {}, {}

        def read(name):
            vals = fmus[name].getReal([v.valueReference for v in outs[name]]) if outs[name] else []
            y.update({(name, v.name): x for v, x in zip(outs[name], vals)})

        def write(name):
            vals = [y[source[(name, v.name)]] for v in ins[name]]
            u.update({(name, v.name): x for v, x in zip(ins[name], vals)})
            if vals:
                fmus[name].setReal([v.valueReference for v in ins[name]], vals)

        def gauss_seidel():
            for c in comps:
                if not ft[c.name]:
                    read(c.name)
            for name in info.order:
                write(name)
                if ft[name]:
                    read(name)

        def jacobi():
            for c in comps:
                read(c.name)
            for c in comps:
                write(c.name)
            for name in info.order:
                if ft[name]:
                    read(name)

        columns = [f"{c.name}.{v.name}" for c in comps for v in outs[c.name]]
        columns += [f"{c.name}.{v.name}" for c in comps for v in ins[c.name]]
        rows = []
        gauss_seidel()                      # initialisation: data-flow order, whatever the algorithm
        for k in range(n_steps + 1):
            try:
                (gauss_seidel if algorithm == "gauss-seidel" else jacobi)()
                rows.append([y[(c.name, v.name)] for c in comps for v in outs[c.name]] +
                            [u[(c.name, v.name)] for c in comps for v in ins[c.name]])
                if k == n_steps:
                    break
                for c in comps:
                    fmus[c.name].doStep(t0 + k * h, h)
            except Exception as e:  # noqa: BLE001 - fmpy's FMICallException
                if "fmi2" not in type(e).__name__.lower() and not hasattr(e, "status"):
                    raise
                raise _Failed(k, np.array(rows[:k])) from None
        return t0 + h * np.arange(n_steps + 1), columns, np.array(rows)
    finally:
        for f in fmus.values():
            try:
                f.terminate()
            except Exception:  # noqa: BLE001
                pass
            f.freeInstance()
        import shutil
        shutil.rmtree(tmp, ignore_errors=True)


def assert_bit_identical(path, algorithm, loop, stop=None, parameter_sets=None):
    raw = runner.simulate(path, algorithm=algorithm, stop=stop, parameter_sets=parameter_sets, loop=loop)
    assert raw.loop == loop
    time, columns, rows = plain_master(path, algorithm, stop, parameter_sets)
    assert raw.columns == columns
    assert raw.time.tobytes() == time.tobytes()
    assert raw.data.shape == rows.shape
    differ = np.flatnonzero(np.any(raw.data.view(np.uint64) != rows.view(np.uint64), axis=0))
    assert not differ.size, f"{path.name} {algorithm}: columns {[columns[i] for i in differ[:5]]} differ"
    assert np.ptp(rows, axis=0).max() > 0            # a run that moves: the comparison means something
    return raw


@pytest.fixture(scope="module")
def fmu_dir(fmus):
    return Path(next(iter(fmus.values()))).parent


@pytest.fixture(params=runner.LOOPS)
def loop(request):
    """Each test with the C stepping loop (``ssp.native``; this environment has a C compiler) and the Python one."""
    if request.param == "c":
        assert native.library() is not None, native.unavailable()
    return request.param


@pytest.mark.parametrize("algorithm", runner.ALGORITHMS)
def test_planar_study_bit_identical(fmu_dir, tmp_path, algorithm, loop):
    assert_bit_identical(build_ssp("study1-rns", fmu_dir, tmp_path), algorithm, loop)


@pytest.mark.parametrize("algorithm", runner.ALGORITHMS)
def test_sensor_system_with_run_time_noise_bit_identical(fmu_dir, tmp_path, algorithm, loop):
    from rnsfmu.families.planar.sensor import build_noisy_ssp, build_sensor_fmu
    build_sensor_fmu(fmu_dir)                       # the sensor FMU is not one of the four the fixture builds
    path = build_noisy_ssp(load_scenario("study1-os"), fmu_dir, tmp_path)
    noise = sspxml.ssv_bytes(sspxml.ParameterSet("noise", [
        sspxml.Parameter("noise.theta_dot_std", "Real", 5e-3), sspxml.Parameter("noise.f_std", "Real", 0.2),
        sspxml.Parameter("noise.seed", "Real", 7.0)]))
    raw = assert_bit_identical(path, algorithm, loop, stop=2.0, parameter_sets={"sensor": noise})
    assert raw.parameters["sensor"]["noise.f_std"] == 0.2


@pytest.mark.parametrize("algorithm", runner.ALGORITHMS)
def test_flexible_base_bit_identical(tmp_path, algorithm, loop):
    path, _ = prepare(load_scenario("flex-rns"), tmp_path)
    assert_bit_identical(path, algorithm, loop, stop=2.0)


@pytest.mark.parametrize("algorithm", runner.ALGORITHMS)
def test_failed_run_partial_rows_bit_identical(fmu_dir, tmp_path, algorithm, loop):
    # a contact 1e7 times stiffer: the plant's RK4 substep is unstable once the tool presses (test_ssp.py)
    path = build_ssp(load_scenario("study1-os", **{"surface.stiffness": 5e11}), fmu_dir, tmp_path)
    with pytest.raises(SSPRunError) as exc:
        runner.simulate(path, algorithm=algorithm, stop=1.0, loop=loop)
    with pytest.raises(_Failed) as plain:
        plain_master(path, algorithm, stop=1.0)
    e, p = exc.value, plain.value
    assert e.step == p.k > 0 and e.component == "plant"
    assert e.partial.data.shape == p.rows.shape and e.partial.data.tobytes() == p.rows.tobytes()
    assert "non-finite" in str(e) and f"returned fmi2Error at t = {e.time:.9g} s (step {e.step})" in str(e)


@pytest.mark.slow
@pytest.mark.parametrize("algorithm", runner.ALGORITHMS)
@pytest.mark.parametrize("scenario", ["panda-rns", "panda-os-sensor"])
def test_panda_bit_identical(tmp_path, scenario, algorithm, loop):
    """The Panda study (15 s), and panda-os with the sensor (encoder, noise, one sample of delay) for 1.5 s (under
    Jacobi, with the sensor's delay and Jacobi's, it diverges at 1.689 s)."""
    sensor = {"sensor.encoder.resolution": 1e-5, "sensor.noise.theta_dot_std": 5e-3, "sensor.noise.f_std": 0.2,
              "sensor.delay.samples": 1, "sensor.noise.seed": 3.0}
    s = load_scenario("panda-rns") if scenario == "panda-rns" else load_scenario("panda-os", **sensor)
    path, _ = prepare(s, tmp_path)
    assert_bit_identical(path, algorithm, loop, stop=None if scenario == "panda-rns" else 1.5)


def test_both_loops_fail_with_the_same_message(fmu_dir, tmp_path):
    assert native.library() is not None, native.unavailable()
    path = build_ssp(load_scenario("study1-os", **{"surface.stiffness": 5e11}), fmu_dir, tmp_path)
    errors = {}
    for loop in runner.LOOPS:
        with pytest.raises(SSPRunError) as exc:
            runner.simulate(path, stop=1.0, loop=loop)
        errors[loop] = exc.value
    assert str(errors["c"]) == str(errors["python"])
    assert (errors["c"].component, errors["c"].time, errors["c"].step) == \
        (errors["python"].component, errors["python"].time, errors["python"].step)


def test_both_loops_report_the_same_progress(fmu_dir, tmp_path):
    """The progress bar gets the same updates from either loop (6001 rows: two blocks of rows, a progress point
    every 30 steps)."""
    assert native.library() is not None, native.unavailable()
    path = build_ssp("study1-rns", fmu_dir, tmp_path)
    calls = {}

    def progress(loop):
        class Bar:
            def __init__(self, total, label):
                calls[loop] = [("open", total, label)]

            def __enter__(self):
                return self

            def __exit__(self, *exc):
                return False

            def update(self, done):
                calls[loop].append(done)
        return Bar
    for loop in runner.LOOPS:
        runner.simulate(path, progress=progress(loop), label="x", loop=loop)
    assert calls["c"] == calls["python"]
    assert calls["c"][:4] == [("open", 6001, "x"), 1, 31, 61] and calls["c"][-1] == 6001


def test_loop_choice_is_checked():
    with pytest.raises(runner.SSPError, match="unknown stepping loop 'fortran'"):
        runner.simulate("nothing.ssp", loop="fortran")


def test_without_a_compiler_the_python_loop_runs(fmu_dir, tmp_path, monkeypatch):
    monkeypatch.setattr(native, "_state", {})                  # this process's loaded loop set aside
    monkeypatch.setenv("RNSFMU_BUILD_DIR", str(tmp_path / "build"))
    monkeypatch.setattr(native, "_compiler", lambda: None)      # as on a machine without $CC, cc or gcc
    assert native.library() is None and native.unavailable() == "no C compiler ($CC, cc or gcc)"
    path = build_ssp("study2-rns", fmu_dir, tmp_path)
    assert runner.simulate(path, stop=0.1).loop == "python"
    with pytest.raises(runner.SSPError, match=r"the C stepping loop is unavailable: no C compiler"):
        runner.simulate(path, stop=0.1, loop="c")
    assert not (tmp_path / "build" / "ssp-loop").exists()


def test_the_loop_is_built_once_into_the_cache(tmp_path, monkeypatch):
    monkeypatch.setattr(native, "_state", {})
    monkeypatch.setenv("RNSFMU_BUILD_DIR", str(tmp_path))
    assert native.cache_dir() == tmp_path / "ssp-loop"
    assert native.library() is not None, native.unavailable()
    built = list((tmp_path / "ssp-loop").iterdir())
    assert len(built) == 1 and built[0].name.startswith("rnsfmu_ssp_loop-"), built
    stamp = built[0].stat().st_mtime_ns
    monkeypatch.setattr(native, "_state", {})
    assert native.library() is not None and built[0].stat().st_mtime_ns == stamp     # reused, not rebuilt
