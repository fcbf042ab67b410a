"""The files the builder puts into an .fmu, for every FMU spec of the project and FMI 2.0, 3.0 and 3.0 scalar,
are the ones the builder wrote before issue 22's merge of builder.py/builder3.py and mdesc.py/mdesc3.py: sha256
of each, compared with tests/data/fmu_writer_identity.json (recorded on the code before that merge).

Nothing is compiled: what is compared is what the builder writes before it calls the compiler (modelDescription.xml,
sources/: the CasADi C, model_config*.h, buildDescription.xml and the copied wrapper and FMI 3.0 headers) and what it
zips besides the binaries (documentation/index.html, the icon). The generation date is fixed (SOURCE_DATE_EPOCH,
which the builder honours). The GUIDs / instantiation tokens need no normalising: they are hashes of the variable
table, the generated C and the wrapper's C files (builder.make_guid), not of the builder's Python source; only the
build key (build.sha256, not an archive member) hashes that, and it is not compared. Left out: the standard FMI 2.0
headers (copied from an installed package, fmi_header_dir); their names are in the recorded listing of sources/.

``python tests/test_fmu_writer_identity.py`` records the JSON anew (only when the outputs are meant to change).
The digests depend on CasADi's code generator and matplotlib (the icon): a different version of either skips.
"""
from __future__ import annotations

import functools
import hashlib
import json
import os
import shutil
import sys
import tempfile
from pathlib import Path

import pytest

DATA = Path(__file__).resolve().parent / "data" / "fmu_writer_identity.json"
VARIANTS = {"fmi2": (2, False), "fmi3": (3, False), "fmi3-scalar": (3, True)}
EPOCH = "1700000000"      # SOURCE_DATE_EPOCH of the recorded generation date


def _planar():
    from rnsfmu.fmu.models import all_specs
    return all_specs()


def _flex():
    from rnsfmu.fmu.flex_models import flex_specs
    return flex_specs()


def _arm(name):
    from rnsfmu.fmu.spatial_models import arm_specs
    from rnsfmu.plant.arms import arm_description
    return arm_specs(arm_description(name), name)


def _path():
    from rnsfmu.fmu.spatial_models import path_spec
    return [path_spec()]


def _sensors():
    from rnsfmu.fmu.sensor_model import arm_sensor_spec, sensor_spec
    return [sensor_spec(3), arm_sensor_spec(7)]


# Every FMU spec of the project, by group: the planar four (with the trajectory), the flexible-base ones, the
# spatial path, the planar and spatial sensors, the Panda's and the FR3's. An FMU in two groups counts in the first.
GROUPS = {"planar": _planar, "flex": _flex, "path": _path, "sensors": _sensors, "panda": lambda: _arm("panda"),
          "fr3": lambda: _arm("fr3")}
SLOW_GROUPS = ("panda", "fr3")      # their specs and C take ~40 s of CPU


@functools.cache
def group_specs(group: str) -> dict:
    return {s.model_identifier: s for s in GROUPS[group]()}


def project_specs() -> dict:
    """model identifier -> (group, spec) of every FMU of the project."""
    out = {}
    for g in GROUPS:
        for mid, s in group_specs(g).items():
            out.setdefault(mid, (g, s))
    return out


def artefacts(spec, fmi_version: int, scalar: bool, work: Path) -> dict[str, bytes]:
    """{archive member: bytes} of what build_fmu puts into the .fmu but the binaries: modelDescription.xml and the
    members of builder.stage (what build_fmu zips after the binaries), the standard FMI 2.0 headers left out."""
    from rnsfmu.fmu import builder, codegen
    bdir = work / "b"
    if bdir.exists():
        shutil.rmtree(bdir)
    if scalar:
        spec = builder.scalar_spec(spec)
    members = builder.stage(spec, codegen.validate(spec), bdir, fmi_version, scalar)
    out = {"modelDescription.xml": (bdir / "modelDescription.xml").read_bytes()}
    for name, what in members:
        out[name] = what if isinstance(what, bytes) else Path(what).read_bytes()
    names = sorted(n[len("sources/"):] for n in out if n.startswith("sources/"))
    if fmi_version == 2:
        for h in builder.FMI_HEADERS:
            del out[f"sources/{h}"]
    out["sources/ (listing)"] = "\n".join(names).encode()
    return out


def digests(spec, fmi_version: int, scalar: bool, work: Path) -> dict[str, str]:
    return {k: hashlib.sha256(v).hexdigest() for k, v in sorted(artefacts(spec, fmi_version, scalar, work).items())}


def versions() -> dict[str, str]:
    import casadi
    import matplotlib
    return {"casadi": casadi.__version__, "matplotlib": matplotlib.__version__}


def record() -> dict:
    os.environ["SOURCE_DATE_EPOCH"] = EPOCH
    table = {}
    with tempfile.TemporaryDirectory() as tmp:
        for mid, (group, spec) in project_specs().items():
            for variant, (v, scalar) in VARIANTS.items():
                table[f"{mid} {variant}"] = {"group": group, "files": digests(spec, v, scalar, Path(tmp))}
                print(mid, variant, file=sys.stderr, flush=True)
    return {"versions": versions(), "source_date_epoch": EPOCH, "digests": table}


def _recorded() -> dict:
    return json.loads(DATA.read_text())


def _cases():
    if not DATA.is_file():            # (recording it anew: test_every_spec_recorded fails without it)
        return
    for key, entry in sorted(_recorded()["digests"].items()):
        marks = [pytest.mark.slow] if entry["group"] in SLOW_GROUPS else []
        yield pytest.param(key, entry, id=key.replace(" ", "-"), marks=marks)


@pytest.mark.parametrize("key,entry", list(_cases()))
def test_fmu_files_unchanged(key, entry, tmp_path, monkeypatch):
    rec = _recorded()
    if rec["versions"] != versions():
        pytest.skip(f"digests recorded with {rec['versions']}, this environment has {versions()}")
    monkeypatch.setenv("SOURCE_DATE_EPOCH", rec["source_date_epoch"])
    mid, variant = key.split(" ")
    spec = group_specs(entry["group"])[mid]
    v, scalar = VARIANTS[variant]
    got = digests(spec, v, scalar, tmp_path)
    assert sorted(got) == sorted(entry["files"]), "the archive's members changed"
    changed = [name for name in got if got[name] != entry["files"][name]]
    assert changed == [], f"{key}: changed {changed}"


@pytest.mark.parametrize("group", [pytest.param(g, marks=[pytest.mark.slow] if g in SLOW_GROUPS else [])
                                   for g in GROUPS])
def test_every_spec_recorded(group):
    """The recorded table has every FMU of each group in every variant."""
    recorded = set(_recorded()["digests"])
    assert {f"{m} {v}" for m in group_specs(group) for v in VARIANTS} <= recorded


if __name__ == "__main__":
    DATA.parent.mkdir(parents=True, exist_ok=True)
    DATA.write_text(json.dumps(record(), indent=1, sort_keys=True) + "\n")
    print(DATA)
