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
