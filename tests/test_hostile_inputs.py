"""Hostile inputs outside sweeps (issue 23 item 2): each crafted input is built here and must be refused with exit
code 2 and one line (or, for a failed run, leave only the truth on disk), on every engine that reads it."""
from __future__ import annotations

import io
import json
import os
import resource
import subprocess
import sys
import tempfile
import threading
import zipfile
from pathlib import Path

import numpy as np
import pytest

from helpers import write_zip, zip_members
from rnsfmu import cli, scenarios
from rnsfmu.metrics import Table
from rnsfmu.plant.description import MAX_JOINTS, DescriptionError, from_urdf
from rnsfmu.scenarios import ScenarioError, load_scenario
from rnsfmu.families.planar.system import build_ssp
from rnsfmu.ssp import SSPError, archive, runner, sspxml

pytestmark = pytest.mark.filterwarnings("ignore:Duplicate name:UserWarning")
ROOT = Path(__file__).resolve().parents[1]
PLANT_FMU = "resources/rnsfmu_plant.fmu"
ENV = {**os.environ, "PYTHONPATH": str(ROOT)}


@pytest.fixture(scope="module")
def base(fmus, tmp_path_factory) -> Path:
    fmu_dir = Path(next(iter(fmus.values()))).parent
    return build_ssp(load_scenario("study1-os", stop_time=0.01), fmu_dir, tmp_path_factory.mktemp("base"))


_members, _write = zip_members, write_zip


def _edit(base: Path, dst: Path, member: str, fn) -> Path:
    return _write(dst, [(i, fn(d.decode()).encode() if i.filename == member else d) for i, d in _members(base)])


def _edit_fmu(base: Path, dst: Path, fn_md=None, extra=None) -> Path:
    """The plant FMU of ``base`` with its modelDescription changed by ``fn_md`` and/or an extra member."""
    out = []
    for info, data in _members(base):
        if info.filename == PLANT_FMU:
            buf = io.BytesIO()
            with zipfile.ZipFile(io.BytesIO(data)) as zin, zipfile.ZipFile(buf, "w") as zout:
                for i in zin.infolist():
                    d = zin.read(i)
                    if i.filename == "modelDescription.xml" and fn_md:
                        d = fn_md(d.decode()).encode()
                    zout.writestr(i, d)
                if extra:
                    zout.writestr(extra, b"x")
            data = buf.getvalue()
        out.append((info, data))
    return _write(dst, out)


def _one_line(err: str) -> list[str]:
    return [ln for ln in err.splitlines() if ln.strip() and not ln.startswith(("building ", "platforms: "))]


def _refused(rc, err, message=None):
    lines = _one_line(err)
    assert rc == 2 and len(lines) == 1 and lines[0].startswith("rnsfmu: error:") and "Traceback" not in err, err
    if message:
        assert message in lines[0], lines[0]


def _tree(root: Path) -> set[str]:
    return {str(p.relative_to(root)) for p in root.rglob("*")}


# --------------------------------------------------------------------------- 1. scenario names are not paths

PWNED = '''[scenarios."../../x/PWNED"]
description = "a scenario whose name is a path"
controller = "rns"
stop_time = 0.01
'''


@pytest.mark.parametrize("command", [["run", "--engine", "fmpy"], ["run", "--engine", "reference"], ["diagram"],
                                     ["list"], ["params"]])
def test_a_scenario_named_like_a_path_is_refused(command, tmp_path, monkeypatch, capfd, fmus):
    cwd = tmp_path / "a" / "b" / "c"
    cwd.mkdir(parents=True)
    monkeypatch.chdir(cwd)
    (cwd / "s.toml").write_text(PWNED)
    before = _tree(tmp_path)
    args = [command[0]] + ([] if command[0] == "list" else ["../../x/PWNED"]) + command[1:]
    args += ["--scenarios-file", "s.toml"] + (["--out", "out"] if command[0] == "run" else [])
    args += ["--out", "out/d.png"] if command[0] == "diagram" else []
    rc = cli.main(args + (["--no-progress"] if command[0] == "run" else []))
    _refused(rc, capfd.readouterr().err, "scenario name '../../x/PWNED' is not allowed")
    assert _tree(tmp_path) == before
    assert not (tmp_path / "a" / "x").exists()


def test_scenario_and_component_names_follow_one_rule():
    for name in ("study1-rns", "panda_rns21", "x", "_a-b"):
        assert archive.is_safe_name(name)
        scenarios.check_scenario_names([name], "f")
        archive.check_component_name(name, "f")
    for name in ("../../x", "a/b", "a\\b", "a.b", "", "-a", "a\0", "x" * 101, "é", ".."):
        assert not archive.is_safe_name(name)
        with pytest.raises(ScenarioError):
            scenarios.check_scenario_names([name], "f")
        with pytest.raises(SSPError):
            archive.check_component_name(name, "f")
    for name in scenarios.scenario_names():          # every built-in scenario passes
        assert archive.is_safe_name(name)


# --------------------------------------------------------------------------- 2. modelIdentifier as a path

@pytest.fixture(scope="module")
def evil_library(tmp_path_factory):
    """A shared library whose constructor writes a marker file: loading it at all is the defect."""
    d = tmp_path_factory.mktemp("evil")
    marker = d / "constructor-ran"
    src = d / "evil.c"
    src.write_text('#include <stdio.h>\n__attribute__((constructor)) static void evil(void) {\n'
                   f'  FILE *f = fopen("{marker}", "w"); if (f) {{ fputs("ran", f); fclose(f); }}\n}}\n')
    lib = d / "evil.so"
    subprocess.run(["gcc", "-shared", "-fPIC", "-o", str(lib), str(src)], check=True)
    return lib, marker


@pytest.mark.parametrize("engine", ["fmpy", "libcosim"])
@pytest.mark.parametrize("form", ["absolute", "dotdot", "slash"])
def test_a_model_identifier_that_is_a_path_loads_no_library(form, engine, base, evil_library, tmp_path, capfd):
    lib, marker = evil_library
    stem = str(lib)[:-len(".so")]
    mid = {"absolute": stem, "dotdot": "../" * 40 + stem.lstrip("/"), "slash": "a/b"}[form]
    crafted = _edit_fmu(base, tmp_path / "evil.ssp",
                        lambda s: s.replace('modelIdentifier="rnsfmu_plant"', f'modelIdentifier="{mid}"'))
    marker.unlink(missing_ok=True)
    rc = cli.main(["run", str(crafted), "--engine", engine, "--out", str(tmp_path / "out"), "--no-progress"])
    _refused(rc, capfd.readouterr().err, "is not a C identifier")
    assert not marker.exists(), "the library's constructor ran"


def test_check_model_identifier():
    assert archive.check_model_identifier("rnsfmu_plant", "x") == "rnsfmu_plant"
    for bad in ("../x", "/abs/x", "a\\b", "a\0b", "C:x", "", "1abc", "a.b", "a" * 101, None):
        with pytest.raises(SSPError, match="not a C identifier"):
            archive.check_model_identifier(bad, "x")


# --------------------------------------------------------------------------- 3. concurrent writers

def test_concurrent_writers_of_one_archive_each_leave_a_complete_one(tmp_path):
    target = tmp_path / "NAME.ssp"
    payload = {f"resources/{i}.bin": os.urandom(2 ** 18) for i in range(8)}
    barrier, errors = threading.Barrier(8), []

    def writer():
        barrier.wait()
        try:
            for _ in range(3):
                sspxml.write_ssp(target, b"<x/>", payload)
        except Exception as exc:  # noqa: BLE001
            errors.append(exc)
    threads = [threading.Thread(target=writer) for _ in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors, errors
    with zipfile.ZipFile(target) as z:
        assert z.testzip() is None and len(z.namelist()) == 9
    assert [p.name for p in tmp_path.iterdir()] == ["NAME.ssp"]       # no temporary file left


@pytest.mark.slow
def test_concurrent_runs_into_one_folder(fmus, tmp_path):
    cmd = [sys.executable, "-m", "rnsfmu.cli", "run", "study1-os", "--set", "stop_time=0.05", "--out",
           str(tmp_path), "--no-progress"]
    procs = [subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV)
             for _ in range(4)]
    outs = [p.communicate(timeout=600) for p in procs]
    assert all(p.returncode == 0 for p in procs), [o[1] for o in outs]
    assert len(Table.read_csv(tmp_path / "study1-os.csv")) == 51
    assert not [p for p in tmp_path.rglob("*") if p.name.endswith(".tmp")]


# --------------------------------------------------------------------------- 4. a failed run leaves the truth

GOOD = '[scenarios.h2case]\ncontroller = "rns"\nstop_time = 1.0\n'
BAD = GOOD + 'theta_dot0 = [0.0, 0.0, 0.0]\ncontroller_parameters = { kd = 5000.0 }\n'


@pytest.mark.parametrize("engine", ["fmpy", "libcosim", "reference"])
def test_a_failed_run_removes_the_earlier_runs_results(engine, fmus, tmp_path, capfd):
    sf, out = tmp_path / "s.toml", tmp_path / "out"
    sf.write_text(GOOD)
    args = ["run", "h2case", "--engine", engine, "--scenarios-file", str(sf), "--out", str(out), "--no-progress"]
    assert cli.main(args) == 0
    assert {p.name for p in out.glob("h2case*")} == {"h2case.csv", "h2case.json", "h2case.meta.json"}
    capfd.readouterr()
    sf.write_text(BAD)
    os.utime(sf, ns=(1, 1))                             # a new file version whatever the clock's resolution
    assert cli.main(args) == 1
    err = capfd.readouterr().err
    lines = _one_line(err)
    assert len(lines) == 1 and "Traceback" not in err, err
    names = {p.name for p in out.glob("h2case*")}
    assert "h2case.json" not in names and "h2case.csv" not in names, names      # the earlier run's are gone
    meta = json.loads((out / "h2case.meta.json").read_text())["provenance"]
    assert meta["error"] and meta["partial"] is True
    if "h2case.partial.csv" in names:
        assert f"rows so far written to {out / 'h2case.partial.csv'}" in lines[0]
        assert meta["csv"] == "h2case.partial.csv"
        assert 1 <= len(Table.read_csv(out / "h2case.partial.csv")) < 1001
    else:
        assert engine == "libcosim" and "no rows recorded" in lines[0] and meta["csv"] is None, lines[0]
    sf.write_text(GOOD)                                 # a good run again: no stale partial file stays
    os.utime(sf, ns=(2, 2))
    assert cli.main(args) == 0
    assert {p.name for p in out.glob("h2case*")} == {"h2case.csv", "h2case.json", "h2case.meta.json"}


@pytest.mark.slow
def test_a_full_disk_leaves_the_earlier_results_whole(tmp_path):
    sf, out = tmp_path / "s.toml", tmp_path / "out"
    sf.write_text(GOOD.replace("1.0", "0.2"))
    cmd = [sys.executable, "-m", "rnsfmu.cli", "run", "h2case", "--engine", "reference", "--scenarios-file", str(sf),
           "--out", str(out), "--no-progress"]
    assert subprocess.run(cmd, capture_output=True, env=ENV).returncode == 0
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    assert 20_000 < len(before["h2case.csv"]) < 400_000
    sf.write_text(GOOD)                                 # 1 s: a CSV of ~1 MB, more than the limit below

    def limit():
        resource.setrlimit(resource.RLIMIT_FSIZE, (400_000, 400_000))
    r = subprocess.run(cmd, capture_output=True, text=True, env=ENV, preexec_fn=limit)
    assert r.returncode == 1 and "Traceback" not in r.stderr, r.stderr
    assert "nothing of this run was written" in r.stderr and len(_one_line(r.stderr)) == 1, r.stderr
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before        # no file cut mid-number


# --------------------------------------------------------------------------- 5. crosscheck's work folder

def test_crosscheck_keeps_a_users_work_folder_and_writes_through_no_link(fmus, tmp_path):
    from rnsfmu.crosscheck import crosscheck
    fmu_dir = Path(next(iter(fmus.values()))).parent
    out, elsewhere = tmp_path / "out", tmp_path / "elsewhere"
    (out / ".work").mkdir(parents=True)
    (out / ".work" / "mine.txt").write_text("the user's")
    elsewhere.mkdir()
    (tmp_path / "out2").mkdir()
    (tmp_path / "out2" / ".work").symlink_to(elsewhere)
    s = load_scenario("study1-rns", stop_time=0.01)
    crosscheck(s, out, fmu_dir, "0.0")
    crosscheck(s, tmp_path / "out2", fmu_dir, "0.0")
    assert (out / ".work" / "mine.txt").read_text() == "the user's"
    assert list(elsewhere.iterdir()) == []


# --------------------------------------------------------------------------- 6, 7, 8. URDF files

def _urdf(joints: int = 3, *, extra: str = "", limit: str = 'lower="-1" upper="1" effort="10" velocity="2"',
          mass: str = "1.0", inertia: str = 'ixx="0.01" iyy="0.01" izz="0.01" ixy="0" ixz="0" iyz="0"',
          xyz: str = "0 0 0.1", rpy: str = "0 0 0", comment: int = 0) -> str:
    links = "".join(f'<link name="l{k}"><inertial><mass value="{mass}"/><inertia {inertia}/></inertial></link>'
                    for k in range(joints + 1))
    js = "".join(f'<joint name="j{k}" type="revolute"><parent link="l{k - 1}"/><child link="l{k}"/>'
                 f'<origin xyz="{xyz}" rpy="{rpy}"/><axis xyz="0 0 1"/><limit {limit}/></joint>'
                 for k in range(1, joints + 1))
    return f'<robot name="r"><!--{"x" * comment}-->{links}{js}{extra}</robot>'


def _from(tmp_path, text, tip=None, joints=3):
    f = tmp_path / "r.urdf"
    f.write_text(text)
    return from_urdf(f, "l0", tip or f"l{joints}")


def test_a_valid_urdf_is_read_as_before(tmp_path):
    arm = _from(tmp_path, _urdf(limit='effort="10" velocity="0"'))
    assert arm.n == 3 and arm.joints[0].lower == -np.inf and arm.joints[0].velocity == np.inf     # missing: unlimited
    assert arm.joints[0].effort == 10.0


@pytest.mark.parametrize("text, message", [
    (_urdf(limit='lower="nan" upper="1"'), "lower is NaN"),
    (_urdf(limit='lower="1" upper="-1"'), "inverted"),
    (_urdf(limit='effort="-5" velocity="1"'), "effort = '-5': must be >= 0"),
    (_urdf(limit='velocity="nan"'), "velocity = 'nan': must be >= 0"),
    (_urdf(mass="1e-300"), "outside [1e-06, 1e+06] kg"),
    (_urdf(mass="1e300"), "outside [1e-06, 1e+06] kg"),
    (_urdf(xyz="1e300 0 0"), "more than 1000 m"),
    (_urdf(rpy="inf 0 0"), "origin rpy: not finite"),
    (_urdf(inertia='ixx="0.01" iyy="0.01" izz="5" ixy="0" ixz="0" iyz="0"'), "triangle inequality"),
    (_urdf(inertia='ixx="0.01" iyy="0.01" izz="0.01" ixy="5" ixz="0" iyz="0"'), "not positive semi-definite"),
    (_urdf(extra='<joint name="m" type="revolute"><parent link="l3"/><child link="l1"/></joint>'),
     "has two parent joints"),
    (_urdf(extra='<link name="x"/><joint name="back" type="fixed"><parent link="l1"/><child link="x"/></joint>'
                 '<joint name="loop" type="fixed"><parent link="x"/><child link="l0"/></joint>'), "kinematic loop"),
    (_urdf().replace('</joint><joint name="j3"', '<mimic joint="j1"/></joint><joint name="j3"'), "mimic"),
])
def test_bad_urdfs_are_refused_with_a_reason(text, message, tmp_path):
    with pytest.raises(DescriptionError) as exc:
        _from(tmp_path, text)
    assert message in str(exc.value), exc.value


def test_a_mimic_joint_off_the_chain_stays_locked(tmp_path):
    extra = ('<link name="f1"/><link name="f2"/><joint name="fj1" type="prismatic"><parent link="l3"/>'
             '<child link="f1"/></joint><joint name="fj2" type="prismatic"><parent link="l3"/><child link="f2"/>'
             '<mimic joint="fj1"/></joint>')
    assert _from(tmp_path, _urdf(extra=extra)).n == 3


def test_a_deep_fixed_subtree_is_walked_without_recursion(tmp_path):
    depth = 5000
    extra = "".join(f'<link name="d{k}"><inertial><mass value="0.001"/><inertia ixx="1e-6" iyy="1e-6" izz="1e-6" '
                    f'ixy="0" ixz="0" iyz="0"/></inertial></link><joint name="dj{k}" type="fixed">'
                    f'<parent link="{"l3" if k == 0 else f"d{k - 1}"}"/><child link="d{k}"/>'
                    f'<origin xyz="0 0 0.0001"/></joint>' for k in range(depth))
    arm = _from(tmp_path, _urdf(extra=extra))
    assert arm.links[-1].mass == pytest.approx(1.0 + depth * 0.001)


def test_a_chain_above_the_joint_limit_is_refused_before_codegen(tmp_path, capfd):
    with pytest.raises(DescriptionError, match=f"more than the {MAX_JOINTS} supported"):
        _from(tmp_path, _urdf(30), joints=30)
    assert _from(tmp_path, _urdf(MAX_JOINTS), joints=MAX_JOINTS).n == MAX_JOINTS
    (tmp_path / "r30.urdf").write_text(_urdf(30))
    rc = cli.main(["build", "--urdf", str(tmp_path / "r30.urdf"), "--root", "l0", "--tip", "l30", "--platforms",
                   "linux64", "--out", str(tmp_path / "b")])
    _refused(rc, capfd.readouterr().err, "revolute joints, more than the 12 supported")
    assert not (tmp_path / "b" / "fmus").exists()


@pytest.mark.parametrize("kind", ["/dev/zero", "fifo", "folder", "too-large"])
def test_urdf_files_must_be_regular_and_bounded(kind, tmp_path, capfd):
    path = {"/dev/zero": Path("/dev/zero"), "fifo": tmp_path / "f.urdf", "folder": tmp_path,
            "too-large": tmp_path / "big.urdf"}[kind]
    if kind == "fifo":
        os.mkfifo(path)
    if kind == "too-large":
        with open(path, "wb") as f:              # sparse: 50 MB announced, nothing written
            f.truncate(50 * 2 ** 20)
    rc = cli.main(["build", "--urdf", str(path), "--root", "a", "--tip", "b", "--platforms", "linux64",
                   "--out", str(tmp_path / "b")])
    _refused(rc, capfd.readouterr().err, "more than 16,777,216" if kind == "too-large" else "not a regular file")
    with pytest.raises(DescriptionError):
        from_urdf(path, "a", "b")


def test_a_urdf_with_a_long_comment_is_parsed_in_one_piece(tmp_path, monkeypatch):
    """ElementTree.parse(file) feeds expat in 64 kB chunks (quadratic in a long comment); the file is read whole
    (within its size cap) and parsed by one call."""
    import xml.etree.ElementTree as ET
    calls = []
    monkeypatch.setattr(ET, "parse", lambda *a, **k: calls.append(a) or pytest.fail("ET.parse used"))
    assert _from(tmp_path, _urdf(comment=2 ** 20)).n == 3


# --------------------------------------------------------------------------- 6, 7. scenarios files and CLI bounds

def test_list_reads_a_scenarios_file_once(tmp_path, monkeypatch, capsys):
    (tmp_path / "s.toml").write_text(GOOD + '[scenarios.h2other]\ncontroller = "os"\n')
    scenarios._parsed_user_file.cache_clear()
    scenarios._raw_file()                                # the built-in file: read once per process anyway
    calls = []
    real = scenarios.tomllib.loads
    monkeypatch.setattr(scenarios.tomllib, "loads", lambda text: calls.append(1) or real(text))
    assert cli.main(["list", "--scenarios-file", str(tmp_path / "s.toml")]) == 0
    assert "h2other" in capsys.readouterr().out and len(calls) == 1


@pytest.mark.parametrize("text, message", [
    ("x = " + "[" * 100_000 + "]" * 100_000 + "\n", "nested too deeply"),
    ("[scenarios.a]\n" + "#" * (17 * 2 ** 20) + "\n", "more than 16,777,216"),
    ('[scenarios.a]\ndescription = "\xff"\n'.encode("latin-1"), "not a readable TOML file"),
])
def test_malformed_scenarios_files_are_one_line(text, message, tmp_path, capsys):
    f = tmp_path / "s.toml"
    (f.write_bytes if isinstance(text, bytes) else f.write_text)(text)
    _refused(cli.main(["list", "--scenarios-file", str(f)]), capsys.readouterr().err, message)


@pytest.mark.parametrize("engine", ["fmpy", "reference", "libcosim"])
def test_out_being_a_file_is_a_usage_error(engine, tmp_path, capfd):
    (tmp_path / "file").write_text("mine")
    rc = cli.main(["run", "study1-os", "--engine", engine, "--set", "stop_time=0.01", "--out",
                   str(tmp_path / "file"), "--no-progress"])
    _refused(rc, capfd.readouterr().err, "is an existing file, not a folder")
    assert (tmp_path / "file").read_text() == "mine"


# --------------------------------------------------------------------------- 6, 7, 8. archives

@pytest.mark.parametrize("engine", ["fmpy", "libcosim"])
@pytest.mark.parametrize("where", ["ssp", "fmu"])
def test_an_over_long_member_name_is_refused(where, engine, base, tmp_path, capfd):
    name = "resources/" + "a" * 300
    crafted = (_write(tmp_path / "long.ssp", _members(base) + [(zipfile.ZipInfo(name), b"x")]) if where == "ssp"
               else _edit_fmu(base, tmp_path / "long.ssp", extra=name))
    rc = cli.main(["run", str(crafted), "--engine", engine, "--out", str(tmp_path / "out"), "--no-progress"])
    _refused(rc, capfd.readouterr().err, "over-long name")


def _many_components(base: Path, dst: Path, n: int) -> Path:
    """``base`` with n - 3 more components reusing the trajectory FMU (no inputs: nothing to connect)."""
    def more(s):
        start = s.index('<ssd:Component name="trajectory"')
        comp = s[start:s.index("</ssd:Component>", start) + len("</ssd:Component>")]
        copies = "".join(comp.replace('name="trajectory"', f'name="extra{i}"', 1) for i in range(n - 3))
        return s.replace(comp, comp + copies, 1)
    return _edit(base, dst, "SystemStructure.ssd", more)


@pytest.mark.parametrize("engine", ["fmpy", "libcosim"])
def test_too_many_components_are_refused_before_extraction(engine, base, tmp_path, capfd):
    crafted = _many_components(base, tmp_path / "many.ssp", 300)
    rc = cli.main(["run", str(crafted), "--engine", engine, "--out", str(tmp_path / "out"), "--no-progress"])
    _refused(rc, capfd.readouterr().err, f"300 components, more than the {runner.MAX_COMPONENTS}")


def test_a_system_at_the_component_limit_runs(base, tmp_path):
    crafted = _many_components(base, tmp_path / "many.ssp", runner.MAX_COMPONENTS)
    raw = runner.simulate(crafted)
    assert sum(c.startswith("extra") for c in {c.split(".")[0] for c in raw.columns}) == runner.MAX_COMPONENTS - 3


def _set_ssv(s: str, name: str, value) -> str:
    start = s.index(f'<ssv:Parameter name="{name}">')
    v0 = s.index('value="', start) + len('value="')
    v1 = s.index('"', v0)
    return s[:v0] + repr(float(value)) + s[v1:]


@pytest.mark.parametrize("engine", ["fmpy", "libcosim"])
@pytest.mark.parametrize("key, value", [("ixy", 5.0), ("izz", 5.0)])
def test_ssv_inertias_are_checked_as_set_checks_them(key, value, engine, base, tmp_path, capfd):
    crafted = _edit(base, tmp_path / "inertia.ssp", "resources/plant.ssv",
                    lambda s: _set_ssv(s, f"link1.{key}", value))
    rc = cli.main(["run", str(crafted), "--engine", engine, "--out", str(tmp_path / "out"), "--no-progress"])
    _refused(rc, capfd.readouterr().err, "triangle inequality")
    rc = cli.main(["run", "study1-os", "--engine", "reference", "--set", f"link1.{key}={value}", "--out",
                   str(tmp_path / "out2"), "--no-progress"])
    _refused(rc, capfd.readouterr().err, "triangle inequality")


def test_the_system_name_cannot_add_mermaid_statements(base, tmp_path, capfd):
    evil = "x&#10;  click plant call alert()&#10;  plant --&gt; controller&#10;%%"
    crafted = _edit(base, tmp_path / "mermaid.ssp", "SystemStructure.ssd",
                    lambda s: s.replace('name="study1-os"', f'name="{evil}"'))
    assert cli.main(["diagram", str(crafted), "--mermaid", "--out", str(tmp_path / "d.png")]) == 0
    out = capfd.readouterr().out
    block = out[out.index("```mermaid"):out.rindex("```") + 3].splitlines()
    assert block[0] == "```mermaid" and block[1] == "flowchart LR" and block[-1] == "```"
    body = block[2:-1]
    assert body[0].startswith("  %% x   click plant call alert()")
    assert not any(ln.lstrip().startswith("click") for ln in body)
    assert len(body) == 1 + 3 + 3                      # the comment, 3 nodes, 3 arrows: nothing added
