"""The studies as SSP 1.0 archives, run on fmpy (Gauss-Seidel, Jacobi) and libcosim, against the reference.

The FMUs come from the session fixture ``fmus`` (build/fmus); the .ssp files and the reference runs are
made once per session. Agreement: for every column, max |engine - reference| <= 1e-9 * max(1, max |reference|)
over the 6001 samples (the absolute differences are about 1e-10 on torques of a few N m).
"""
from __future__ import annotations

import io
import re
import tempfile
import zipfile
from pathlib import Path

import numpy as np
import pytest
from lxml import etree

from rnsfmu.scenarios import load_scenario, scenario_names
from rnsfmu.families.planar import system as study
from rnsfmu.engines import run_ssp, run_ssp_libcosim
from rnsfmu.families.planar.system import build_ssp
from rnsfmu.ssp import SSPError, SSPRunError, runner, sspxml

SCENARIOS = scenario_names("planar")       # the spatial scenarios have their own system (rnsfmu.families.spatial.study)
TOL = 1e-9


@pytest.fixture(scope="session")
def ssp_dir(fmus, tmp_path_factory):
    d = tmp_path_factory.mktemp("ssp")
    fmu_dir = Path(next(iter(fmus.values()))).parent
    for name in SCENARIOS:
        build_ssp(name, fmu_dir, d)
    return d


@pytest.fixture(scope="session")
def fmu_dir(fmus):
    return Path(next(iter(fmus.values()))).parent


_ref_cache: dict = {}


def reference(name, delay):
    from rnsfmu.families.planar.study import simulate
    key = (name, delay)
    if key not in _ref_cache:
        _ref_cache[key] = simulate(load_scenario(name), delay=delay, progress=False)
    return _ref_cache[key]


def assert_agrees(table, ref, what):
    assert table.columns == ref.columns, what
    assert table.data.shape == ref.data.shape, what
    assert np.all(np.isfinite(table.data)), what
    scale = np.maximum(1.0, np.max(np.abs(ref.data), axis=0))
    err = np.max(np.abs(table.data - ref.data), axis=0) / scale
    worst = int(np.argmax(err))
    assert err[worst] <= TOL, f"{what}: column {ref.columns[worst]} differs by {err[worst]:.3g} (relative to scale)"
    diff = float(np.max(np.abs(table.data - ref.data)))
    print(f"\n[{what}] max abs difference {diff:.3g}, relative to max(1, |column|) {err[worst]:.3g}")
    return diff


# --------------------------------------------------------------------------- the archives

def test_archive_layout_and_schema(ssp_dir):
    schema_dir = Path(__import__("fmpy.ssp", fromlist=["x"]).__file__).parent / "schema"
    ssd_schema = etree.XMLSchema(etree.parse(str(schema_dir / "SystemStructureDescription.xsd")))
    ssv_schema = etree.XMLSchema(etree.parse(str(schema_dir / "SystemStructureParameterValues.xsd")))
    for name in SCENARIOS:
        with zipfile.ZipFile(ssp_dir / f"{name}.ssp") as z:
            names = z.namelist()
            assert "SystemStructure.ssd" in names
            assert sorted(n for n in names if n.endswith(".ssv")) == [f"resources/{c}.ssv" for c in
                                                                      sorted(study.COMPONENTS)]
            assert len([n for n in names if n.startswith("resources/") and n.endswith(".fmu")]) == 3
            ssd = etree.parse(io.BytesIO(z.read("SystemStructure.ssd")))
            assert ssd_schema.validate(ssd), ssd_schema.error_log
            for n in names:
                if n.endswith(".ssv"):
                    assert ssv_schema.validate(etree.parse(io.BytesIO(z.read(n)))), (n, ssv_schema.error_log)
        # every connector typed, every Real unit defined in ssd:Units; the OSP step and the stop time
        root = ssd.getroot()
        units = {u.get("name") for u in root.iterfind("ssd:Units/ssc:Unit", sspxml.NS)}
        for con in root.iterfind(".//ssd:Connector", sspxml.NS):
            real = con.find("ssc:Real", sspxml.NS)
            assert real is not None and (real.get("unit") is None or real.get("unit") in units)
        s = load_scenario(name)
        assert sspxml.default_experiment(ssd) == (0.0, s.stop_time, s.sampling_period)


def test_parameter_sets_come_from_the_scenario(ssp_dir):
    s = load_scenario("study2-rns")
    with tempfile.TemporaryDirectory() as tmp:
        info = runner.load(ssp_dir / "study2-rns.ssp", tmp)
    bound = {c.name: {b.name: b.value for b in c.parameters} for c in info.components}
    expected = study.parameter_values(s)
    for comp, values in expected.items():
        assert set(bound[comp]) == set(values)
        for k, v in values.items():
            assert float(bound[comp][k]) == pytest.approx(v, rel=0, abs=0), (comp, k)
    assert bound["plant"]["theta_dot0[1]"] == s.theta_dot0[0] != 0.0
    assert info.order == ["trajectory", "controller", "plant"]
    assert len(info.connections) == len(study.connections(3))


# --------------------------------------------------------------------------- engines vs the reference

@pytest.mark.parametrize("name", SCENARIOS)
def test_fmpy_gauss_seidel_equals_reference(ssp_dir, name):
    t = run_ssp(ssp_dir / f"{name}.ssp", "gauss-seidel")
    assert_agrees(t, reference(name, False), f"{name} fmpy gauss-seidel")


@pytest.mark.parametrize("name", SCENARIOS)
def test_fmpy_jacobi_equals_reference_with_delay(ssp_dir, name):
    t = run_ssp(ssp_dir / f"{name}.ssp", "jacobi")
    assert_agrees(t, reference(name, True), f"{name} fmpy jacobi")


def _controller_starts_singular(fmu_dir) -> bool:
    from fmpy import read_model_description
    md = read_model_description(str(fmu_dir / "rnsfmu_rns_controller.fmu"))
    return all(float(v.start) == 0.0 for v in md.modelVariables if v.name.startswith("theta["))


@pytest.mark.parametrize("name", SCENARIOS)
def test_libcosim_equals_reference_with_delay(ssp_dir, fmu_dir, name):
    # libcosim reads the controller's outputs in initialisation mode BEFORE it sets any input (not even the .ssv
    # start values of inputs): with input start values theta = 0 (the stretched, singular arm) the law is
    # non-finite, the FMU returns fmi2Error and libcosim terminates the process.
    assert not _controller_starts_singular(fmu_dir), "controller FMU inputs must start at a regular configuration"
    t = run_ssp_libcosim(ssp_dir / f"{name}.ssp")
    assert_agrees(t, reference(name, True), f"{name} libcosim")


def test_option_parameter_reaches_every_engine(fmu_dir, tmp_path):
    """RNS-C's fb_mode (an Integer option, 0..2) bound in the .ssv is applied by fmpy and by libcosim: with
    fb_mode = 1 (delayed F_B) each run equals the reference simulation with the same option to 1e-9.

    Why an Integer and not an FMI Enumeration (measured with libcosimpy 0.0.x): libcosim silently ignores an
    ssv:Integer value bound to an Enumeration variable (its run equalled fb_mode = 0 to 2e-10) and aborts on an
    ssv:Enumeration value (ssp_parser.cpp: Internal error). So the option stays an Integer with min/max."""
    from fmpy import read_model_description
    var = next(v for v in read_model_description(str(fmu_dir / "rnsfmu_rns_controller.fmu")).modelVariables
               if v.name == "fb_mode")
    assert var.type == "Integer" and (var.min, var.max) == ("0", "2")
    s = load_scenario("study1-rns", fb_mode=1, stop_time=0.5)
    path = build_ssp(s, fmu_dir, tmp_path)
    with zipfile.ZipFile(path) as z:
        ssv = z.read("resources/controller.ssv").decode()
    assert re.search(r'<ssv:Parameter name="fb_mode">\s*<ssv:Integer value="1"/>', ssv)
    from rnsfmu.families.planar.study import simulate
    base = simulate(load_scenario("study1-rns", stop_time=0.5), delay=True, progress=False)
    for table, delay in ((run_ssp(path, "gauss-seidel"), False), (run_ssp(path, "jacobi"), True),
                         (run_ssp_libcosim(path), True)):
        assert_agrees(table, simulate(s, delay=delay, progress=False), f"fb_mode = 1, delay {delay}")
    assert np.max(np.abs(table["tau[1]"] - base["tau[1]"])) > 1e-6      # and 1 is not 0


# --------------------------------------------------------------------------- bad input

def _rewrite(src: Path, dst: Path, member: str, fn=None, drop=False) -> Path:
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w") as zout:
        for item in zin.infolist():
            if item.filename == member:
                if drop:
                    continue
                zout.writestr(item.filename, fn(zin.read(item.filename).decode()).encode())
            else:
                zout.writestr(item, zin.read(item.filename))
    return dst


@pytest.fixture
def base(ssp_dir):
    return ssp_dir / "study1-os.ssp"


def _ssd_edit(base, tmp_path, fn, name="bad.ssp"):
    return _rewrite(base, tmp_path / name, "SystemStructure.ssd", fn)


def test_malformed_ssd(base, tmp_path):
    bad = _ssd_edit(base, tmp_path, lambda s: s.replace("</ssd:Elements>", "</ssd:Elementz>"))
    with pytest.raises(SSPError, match=r"bad.ssp/SystemStructure.ssd: not well-formed XML.*line"):
        run_ssp(bad)


def test_schema_invalid_ssd(base, tmp_path):
    bad = _ssd_edit(base, tmp_path, lambda s: s.replace('kind="input"', 'kind="sideways"', 1))
    with pytest.raises(SSPError, match=r"(?s)SystemStructure.ssd: not a valid SSP 1.0 SSD.*line \d+.*kind"):
        run_ssp(bad)


def test_missing_fmu(base, tmp_path):
    bad = _rewrite(base, tmp_path / "bad.ssp", "resources/rnsfmu_plant.fmu", drop=True)
    with pytest.raises(SSPError, match=r"<Component name='plant'> \(line \d+\).*resources/rnsfmu_plant.fmu"
                                       r".*not in the archive"):
        run_ssp(bad)


def test_unknown_connector(base, tmp_path):
    bad = _ssd_edit(base, tmp_path, lambda s: s.replace('name="f_meas"', 'name="f_measured"'))
    with pytest.raises(SSPError, match=r"<Connector name='f_measured'> of component 'controller' \(line \d+\)"
                                       r": the FMU .* has no variable"):
        run_ssp(bad)


def test_unknown_parameter(base, tmp_path):
    bad = _rewrite(base, tmp_path / "bad.ssp", "resources/plant.ssv",
                   lambda s: s.replace('name="surface.stiffness"', 'name="surface.stiffnes"'))
    with pytest.raises(SSPError, match=r"resources/plant.ssv: <Parameter name='surface.stiffnes'> \(line \d+\)"
                                       r": component 'plant' .* has no variable"):
        run_ssp(bad)


def test_type_mismatch(base, tmp_path):
    def fn(s):
        return re.sub(r'(<ssd:Connector name="x_des" kind="input">\s*)<ssc:Real unit="m"/>', r"\1<ssc:Integer/>", s)
    bad = _ssd_edit(base, tmp_path, fn)
    with pytest.raises(SSPError, match=r"<Connector name='x_des'> of component 'controller'.*type Integer but the "
                                       r"FMU's variable is Real"):
        run_ssp(bad)


def test_unit_mismatch_on_connection(base, tmp_path):
    bad = _ssd_edit(base, tmp_path, lambda s: s.replace(
        'startElement="plant" startConnector="f_normal"', 'startElement="plant" startConnector="theta[1]"'))
    with pytest.raises(SSPError, match=r"<Connection> \(line \d+\) plant.theta\[1\] -> controller.f_meas: "
                                       r"unit mismatch \('rad' -> 'N'\)"):
        run_ssp(bad)


def test_unit_mismatch_on_connector(base, tmp_path):
    def fn(s):
        return re.sub(r'(<ssd:Connector name="f_normal" kind="output">\s*)<ssc:Real unit="N"/>',
                      r'\1<ssc:Real unit="N.m"/>', s)
    bad = _ssd_edit(base, tmp_path, fn)
    with pytest.raises(SSPError, match=r"<Connector name='f_normal'> of component 'plant'.*unit 'N.m' but the "
                                       r"FMU's variable has unit 'N'"):
        run_ssp(bad)


def _transformed(base, tmp_path, attrs, name="lin.ssp"):
    """study1-os with plant.f_normal -> controller.f_meas through an ssc:LinearTransformation of ``attrs``."""
    return _ssd_edit(base, tmp_path, lambda s: re.sub(
        r'(<ssd:Connection startElement="plant" startConnector="f_normal"[^>]*)/>',
        rf'\1><ssc:LinearTransformation {attrs}/></ssd:Connection>', s), name)


@pytest.mark.parametrize("algorithm", runner.ALGORITHMS)
def test_a_linear_transformation_reaches_the_input(base, tmp_path, algorithm):
    """factor * output + offset is what the input gets (recorded as set, both stepping loops, the same bits); the
    identity transformation changes nothing; libcosim runs the same archive to the same signals."""
    path = _transformed(base, tmp_path, 'factor="2.0" offset="0.5"')
    runs = {loop: runner.simulate(path, algorithm, stop=0.2, loop=loop) for loop in runner.LOOPS}
    c, py = runs["c"], runs["python"]
    assert np.array_equal(c.data, py.data)
    col = {n: i for i, n in enumerate(c.columns)}
    f_out, f_in = c.data[:, col["plant.f_normal"]], c.data[:, col["controller.f_meas"]]
    assert np.array_equal(f_in, 2.0 * f_out + 0.5)      # row k: the input set at t_k from the output read at t_k
    assert np.max(np.abs(f_out)) > 0.05                                    # a force that is not zero
    plain = runner.simulate(base, algorithm, stop=0.2)
    ident = runner.simulate(_transformed(base, tmp_path, 'factor="1" offset="0"', "id.ssp"), algorithm, stop=0.2)
    assert np.array_equal(ident.data, plain.data) and not np.array_equal(c.data, plain.data)
    if algorithm == "jacobi":
        from rnsfmu.ssp.cosim import have_libcosim
        if have_libcosim():
            lc = run_ssp_libcosim(path, stop=0.2)
            ours = run_ssp(path, "jacobi", stop=0.2)
            assert_agrees(lc, ours, "libcosim with the LinearTransformation")


@pytest.mark.parametrize("attrs, message", [('factor="INF"', "factor='INF' is not a finite number"),
                                            ('offset="NaN"', "offset='NaN' is not a finite number")])
def test_a_bad_linear_transformation_is_refused(base, tmp_path, attrs, message):
    with pytest.raises(SSPError, match=r"plant.f_normal -> controller.f_meas: ssc:LinearTransformation " + message):
        run_ssp(_transformed(base, tmp_path, attrs))


def test_a_mapping_transformation_is_refused_not_ignored(base, tmp_path):
    bad = _ssd_edit(base, tmp_path, lambda s: re.sub(
        r'(<ssd:Connection startElement="plant" startConnector="f_normal"[^>]*)/>',
        r'\1><ssc:BooleanMappingTransformation><ssc:MapEntry source="true" target="false"/>'
        r'</ssc:BooleanMappingTransformation></ssd:Connection>', s))
    with pytest.raises(SSPError, match=r"plant.f_normal -> controller.f_meas: the connection has an "
                                       r"ssc:BooleanMappingTransformation"):
        run_ssp(bad)


def test_unconnected_input(base, tmp_path):
    bad = _ssd_edit(base, tmp_path, lambda s: re.sub(
        r'\s*<ssd:Connection startElement="plant" startConnector="f_normal"[^>]*/>', "", s))
    with pytest.raises(SSPError, match=r"input controller.f_meas .* is not connected"):
        run_ssp(bad)


@pytest.mark.parametrize("step, message", [(0.0, "must be positive"), (-1e-3, "must be positive"),
                                           (7e-4, "does not divide"), (float("nan"), "must be positive")])
def test_bad_step(base, step, message):
    with pytest.raises(SSPError, match=message):
        run_ssp(base, step=step)


def test_libcosim_step_must_be_whole_nanoseconds(base):
    with pytest.raises(SSPError, match="nanoseconds"):
        run_ssp_libcosim(base, step=1e-3 / 3, stop=1e-3)


def test_fmu_error_during_the_run_names_component_and_time(fmu_dir, tmp_path):
    # a contact 1e7 times stiffer: the plant's RK4 substep (0.1 ms) is unstable once the tool presses
    path = build_ssp(load_scenario("study1-os", **{"surface.stiffness": 5e11}), fmu_dir, tmp_path)
    with pytest.raises(SSPRunError) as exc:
        run_ssp(path, stop=1.0)
    e = exc.value
    assert e.component == "plant" and 0 < e.time < 1.0 and e.step == round(e.time / 1e-3)
    assert re.search(r"component 'plant' \(resources/rnsfmu_plant.fmu\): fmi2\w+.* returned fmi2Error at t = ",
                     str(e)), str(e)
    assert "non-finite" in str(e)
    assert e.partial is not None and len(e.partial.time) == e.step


def test_nan_parameter_is_refused_before_the_run(base, tmp_path):
    """The archive check refuses a NaN binding before any FMU is instantiated (the FMU refuses it too:
    test_fmu_wrapper.py::test_bad_arguments)."""
    bad = _rewrite(base, tmp_path / "bad.ssp", "resources/controller.ssv", lambda s: re.sub(
        r'(<ssv:Parameter name="kp">\s*<ssv:Real value=")[^"]*', r"\1NaN", s))
    with pytest.raises(SSPError, match=r"controller.ssv: <Parameter name='kp'> \(line \d+\): controller.kp = nan "
                                       r"is not finite"):
        run_ssp(bad)


def test_libcosim_reports_fmu_error(fmu_dir, tmp_path):
    path = build_ssp(load_scenario("study1-os", **{"surface.stiffness": 5e11}), fmu_dir, tmp_path)
    with pytest.raises(SSPRunError, match="libcosim run of study1-os.ssp") as exc:
        run_ssp_libcosim(path, stop=1.0)
    if not _controller_starts_singular(fmu_dir):
        assert "stopped at t = " in str(exc.value) and exc.value.component == "plant", str(exc.value)


def test_cli_engine_functions(fmu_dir, tmp_path):
    """run_fmpy / run_libcosim take the CLI's (scenario, out_dir, delay=..., progress=...) and return the Table."""
    from rnsfmu.families.planar.study import simulate
    from rnsfmu.engines import run_fmpy, run_libcosim
    s = load_scenario("study1-rns", stop_time=0.2)
    for delay in (False, True):
        t = run_fmpy(s, tmp_path, delay=delay, progress=False, fmu_dir=fmu_dir)
        assert (tmp_path / "ssp" / "study1-rns.ssp").is_file()
        assert_agrees(t, simulate(s, delay=delay, progress=False), f"run_fmpy delay={delay}")
    with pytest.raises(SSPError, match="Jacobi"):
        run_libcosim(s, tmp_path, delay=False, fmu_dir=fmu_dir)


def test_cli_runs_an_ssp_file(ssp_dir, tmp_path, capsys):
    """`rnsfmu run FILE.ssp` (fmpy, Gauss-Seidel; --delay: Jacobi) writes the CSV and the figures of the archive."""
    import json
    from rnsfmu import cli
    from rnsfmu.metrics import Table
    path = ssp_dir / "study1-os.ssp"
    assert cli.main(["run", str(path), "--out", str(tmp_path / "gs"), "--no-progress"]) == 0
    assert cli.main(["run", str(path), "--delay", "--out", str(tmp_path / "jac"), "--no-progress"]) == 0
    gs, jac = Table.read_csv(tmp_path / "gs" / "study1-os.csv"), Table.read_csv(tmp_path / "jac" / "study1-os.csv")
    assert len(gs) == len(jac) == 6001
    assert abs(gs["tau[1]"] - jac["tau[1]"]).max() > 0        # the one-sample delay shows
    assert json.loads((tmp_path / "gs" / "study1-os.json").read_text())["peak_qd_norm"] > 0
    assert cli.main(["run", str(path), "--set", "kp=1"]) == 2
    assert "no --set" in capsys.readouterr().err
