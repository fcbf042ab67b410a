"""The one builder's FMI version arguments (issue 22: builder.py and builder3.py merged), nothing compiled:

* ``fmi_version`` other than 2 or 3, and ``scalar`` with FMI 2.0, are refused before anything is written;
* the build key has the version and the variant in it (an FMI 3.0 build never reuses an FMI 2.0 one's stamp);
* ``stage`` writes each version's own files (face, headers, model_config3.h and the adjoint only in FMI 3.0),
  and the archive's icon under the version's name; the scalar variant under its own model identifier;
* ``check_binary`` and ``mdesc`` refuse a version they do not know.
The bytes of every file are tests/test_fmu_writer_identity.py's."""
from __future__ import annotations

import pytest

from rnsfmu.fmu import builder, codegen, mdesc
from rnsfmu.fmu.models import trajectory_spec


def test_refused_before_anything_is_written(tmp_path):
    spec = trajectory_spec()
    with pytest.raises(builder.BuildError, match="2 or 3"):
        builder.build_fmu(spec, tmp_path, fmi_version=1)
    with pytest.raises(builder.BuildError, match="scalar is an FMI 3.0 option"):
        builder.build_fmu(spec, tmp_path, scalar=True)
    with pytest.raises(builder.BuildError, match="scalar is an FMI 3.0 option"):
        builder.needs_build(spec, tmp_path, fmi_version=2, scalar=True)
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(builder.BuildError, match="2 or 3"):
        builder.check_binary(tmp_path / "x.so", "linux64", fmi_version=4)
    with pytest.raises(ValueError, match="2 or 3"):
        mdesc.build_description(spec, [], fmi_version=4)


def test_the_build_key_has_version_and_variant(tmp_path):
    spec = trajectory_spec()
    keys = {(v, s): builder.input_hash(spec, "-O2", fmi_version=v, scalar=s) for v, s in ((2, False), (3, False),
                                                                                           (3, True))}
    assert len(set(keys.values())) == 3
    assert keys[(2, False)] == builder.input_hash(spec, "-O2")
    assert builder.needs_build(spec, tmp_path, fmi_version=3)


@pytest.mark.parametrize("fmi_version,scalar", [(2, False), (3, False), (3, True)])
def test_stage_writes_the_versions_own_files(tmp_path, monkeypatch, fmi_version, scalar):
    monkeypatch.setenv("SOURCE_DATE_EPOCH", "0")
    spec = trajectory_spec()
    built = builder.scalar_spec(spec) if scalar else spec
    members = dict(builder.stage(built, codegen.validate(built), tmp_path / "b", fmi_version, scalar))
    mid = built.model_identifier
    v = builder.VERSIONS[fmi_version]
    names = {n.split("/", 1)[1] for n in members if n.startswith("sources/")}
    other = builder.VERSIONS[5 - fmi_version]
    assert set(v.wrapper_files) | set(v.headers) <= names
    assert not (names & ({other.face} | set(other.headers)))
    assert ({"model_config3.h", f"{mid}_adjoint.c", f"{mid}_adjoint.h"} <= names) == (fmi_version == 3)
    icon = {2: "model.png", 3: "terminalsAndIcons/icon.png"}[fmi_version]
    assert icon in members and isinstance(members[icon], bytes)
    md = (tmp_path / "b" / "modelDescription.xml").read_text()
    assert f'fmiVersion="{fmi_version}.0"' in md and f'modelIdentifier="{mid}"' in md
    assert mid.endswith(builder.SCALAR_SUFFIX) == scalar


@pytest.mark.parametrize("argv,fmi_version,scalar,ids", [
    (["--fmi", "3"], 3, False, ["rnsfmu_plant", "rnsfmu_rns_controller", "rnsfmu_os_controller", "rnsfmu_trajectory"]),
    (["--fmi", "3", "--scalar"], 3, True, ["rnsfmu_plant", "rnsfmu_rns_controller", "rnsfmu_os_controller",
                                            "rnsfmu_trajectory"]),
    (["--fmi", "3", "--scalar", "--arm", "panda"], 3, True, ["rnsfmu_panda_plant", "rnsfmu_panda_rns_controller",
                                                              "rnsfmu_panda_os_controller", "rnsfmu_path"]),
])
def test_cli_build_fmi3_goes_through_the_one_builder(tmp_path, monkeypatch, capsys, argv, fmi_version, scalar, ids):
    """``rnsfmu build --fmi 3 [--scalar] [--arm A]`` builds each FMU with build_fmu(..., fmi_version=3, scalar)
    into OUT/fmus3 and packs no .ssp (build_fmu replaced by a recorder: nothing compiled)."""
    from rnsfmu import cli
    from rnsfmu.fmu import models
    calls = []

    def fake(spec, out_dir, fmi_version=2, scalar=False, **kw):
        calls.append((spec.model_identifier, fmi_version, scalar, out_dir))
        return tmp_path / "fmus3" / f"{spec.model_identifier}{builder.SCALAR_SUFFIX if scalar else ''}.fmu"
    monkeypatch.setattr(models, "build_fmu", fake)
    assert cli.main(["build", *argv, "--platforms", "linux64", "--out", str(tmp_path)]) == 0
    assert calls == [(m, fmi_version, scalar, tmp_path / "fmus3") for m in ids]
    out = capsys.readouterr().out.split()
    assert out == [str(tmp_path / "fmus3" / f"{m}{builder.SCALAR_SUFFIX if scalar else ''}.fmu") for m in ids]
