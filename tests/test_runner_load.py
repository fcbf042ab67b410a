"""``ssp.runner.load``: what it extracts of each FMU (``needed_to_run``: the model description, binaries and
resources; not the sources, documentation or icon) and the system it reads off the validated SSD itself (the same
components, connectors and parameter bindings as fmpy's ``read_ssd``, which it no longer calls)."""
from __future__ import annotations

import zipfile
from pathlib import Path

import pytest

from rnsfmu.families.planar.sensor import build_noisy_ssp, build_sensor_fmu
from rnsfmu.families.planar.system import build_ssp
from rnsfmu.scenarios import load_scenario
from rnsfmu.ssp import SSPError, runner


@pytest.fixture(scope="module")
def archives(fmus, tmp_path_factory):
    d = tmp_path_factory.mktemp("load")
    fmu_dir = Path(next(iter(fmus.values()))).parent
    build_sensor_fmu(fmu_dir)                       # the noisy system's sensor FMU (not one of the four)
    return {"study1-rns": build_ssp("study1-rns", fmu_dir, d),
            "noisy": build_noisy_ssp(load_scenario("study1-rns"), fmu_dir, d / "noisy")}


def test_only_what_a_run_needs_is_extracted(archives, tmp_path):
    info = runner.load(archives["study1-rns"], tmp_path)
    for c in info.components:
        mid = c.model_description.coSimulation.modelIdentifier
        files = sorted(str(p.relative_to(c.unzipdir)) for p in Path(c.unzipdir).rglob("*") if p.is_file())
        assert files == ["binaries/linux64/" + mid + ".so", "modelDescription.xml"], files
        with zipfile.ZipFile(archives["study1-rns"]) as z, zipfile.ZipFile(z.open(c.source)) as fz:
            names = fz.namelist()
        assert any(n.startswith("sources/") for n in names) and any(n.startswith("documentation/") for n in names)
        assert all(runner.needed_to_run(n) == (n in files or n.startswith("resources/")) for n in names), names


def test_needed_to_run():
    keep = ["modelDescription.xml", "binaries/linux64/x.so", "binaries/win64/x.dll", "resources/table.csv"]
    drop = ["sources/x.c", "documentation/index.html", "model.png", "extra/a", "modelDescription.xml.bak"]
    assert all(map(runner.needed_to_run, keep)) and not any(map(runner.needed_to_run, drop))


@pytest.mark.parametrize("name", ["study1-rns", "noisy"])
def test_the_system_as_fmpy_reads_it(archives, tmp_path, name):
    from fmpy.ssp.ssd import read_ssd
    path = archives[name]
    info = runner.load(path, tmp_path)
    ssd = read_ssd(str(path), validate=False)
    assert info.name == ssd.system.name or info.name == ssd.name
    assert [(c.name, c.source) for c in info.components] == [(e.name, e.source) for e in ssd.system.elements]
    for c, e in zip(info.components, ssd.system.elements):
        fmpy_bound = [(p.name, p.type) for b in e.parameterBindings for s in b.parameterValues for p in s.parameters]
        assert [(b.name, b.type) for b in c.parameters] == fmpy_bound, c.name
    assert len(info.components) == (4 if name == "noisy" else 3)


def test_signal_dictionary_reference_is_refused(archives, tmp_path):
    src, bad = archives["study1-rns"], tmp_path / "bad.ssp"
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(bad, "w") as zout:
        for item in zin.infolist():
            data = zin.read(item.filename)
            if item.filename == "SystemStructure.ssd":
                data = data.replace(b"</ssd:Elements>",
                                    b'<ssd:SignalDictionaryReference name="sd" dictionary="d"/></ssd:Elements>')
            zout.writestr(item, data)
    with pytest.raises(SSPError, match=r"bad.ssp/SystemStructure.ssd.*line \d+.*SignalDictionaryReference elements "
                                       r"are not supported"):
        runner.load(bad, tmp_path / "x")
