"""Source FMUs that link together (issue 14 item 3).

The four planar FMUs (plant, RNS-C, OS-C, trajectory; the session's, build/fmus) are extracted
into a folder of this test; their ``sources/`` are compiled as ``sources/buildDescription.xml`` says (its
SourceFiles, FMI2_FUNCTION_PREFIX = ``<modelIdentifier>_``) and statically linked into
ONE C program with a small master: trajectory -> controller <-> plant, once with RNS-C
and once with OS-C (each with its own plant instance), for N_STEPS communication steps.
Its outputs must equal, to 1e-12, the same master run in Python over the shared libraries
of ``binaries/`` (fmpy's ctypes FMU2Slave).

Also shown: the shipped fmi2Functions.h is the standard one (it honours the prefix), every
global symbol of the prefixed objects carries the model identifier, and without the prefix
two FMUs do not link (duplicate fmi2 symbols).
"""
from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

fmpy = pytest.importorskip("fmpy")
from fmpy import extract, read_model_description  # noqa: E402
from fmpy.fmi2 import FMU2Slave  # noqa: E402
from fmpy.model_description import read_build_description  # noqa: E402

from rnsfmu.fmu import builder  # noqa: E402
from test_fmu_wrapper import live_logger_proxy  # noqa: E402
from rnsfmu.families.planar.system import connections

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")

CC = "gcc"
IDS = ("rnsfmu_trajectory", "rnsfmu_rns_controller", "rnsfmu_os_controller", "rnsfmu_plant")
N_STEPS, H = 300, 1e-3
SYSTEMS = (("rns", "rnsfmu_rns_controller"), ("os", "rnsfmu_os_controller"))
COMPONENT = {"trajectory": "rnsfmu_trajectory", "plant": "rnsfmu_plant"}
FUNCTIONS = ("Instantiate", "SetupExperiment", "EnterInitializationMode", "ExitInitializationMode",
             "SetReal", "GetReal", "DoStep", "Terminate", "FreeInstance")


@pytest.fixture(scope="module")
def built(fmus, tmp_path_factory):
    """model identifier -> (extracted folder, model description), the four planar FMUs of the session (conftest's
    ``fmus``: built once, not again here) extracted here."""
    out = tmp_path_factory.mktemp("link_fmus")
    res = {}
    for mid in IDS:
        d = Path(extract(str(fmus[mid]), str(out / f"{mid}_unzipped")))
        res[mid] = (d, read_model_description(str(d)))
    return res


def _run(cmd, what, ok=True):
    r = subprocess.run([str(c) for c in cmd], capture_output=True, text=True)
    if ok and r.returncode != 0:
        raise AssertionError(f"{what} failed: {' '.join(map(str, cmd))}\n{r.stdout}{r.stderr}")
    return r


def compile_fmu(src: Path, obj_dir: Path, prefix: bool = True) -> list[Path]:
    """The SourceFiles of src/buildDescription.xml, compiled with its preprocessor definitions."""
    (bc,) = read_build_description(str(src / "buildDescription.xml"))
    (fs,) = bc.sourceFileSets
    defs = [f"-D{d.name}={d.value}" for d in fs.preprocessorDefinitions] if prefix else []
    obj_dir.mkdir(parents=True, exist_ok=True)
    objs = []
    for name in fs.sourceFiles:
        flags = builder.WRAPPER_FLAGS if name in builder.WRAPPER_SOURCES else builder.generated_flags()
        obj = obj_dir / (Path(name).stem + ".o")
        _run([CC, *flags, "-O2", *defs, "-I", src, "-c", src / name, "-o", obj], f"compiling {name}")
        objs.append(obj)
    return objs


def vr_of(md) -> dict[str, int]:
    return {v.name: v.valueReference for v in md.modelVariables}


def outputs_of(md) -> list[int]:
    return [v.valueReference for v in md.modelVariables if v.causality == "output"]


def master_c(built) -> str:
    """A C master over the prefixed functions of the four FMUs (all value references from the modelDescriptions)."""
    n = sum(1 for v in built["rnsfmu_plant"][1].modelVariables if v.name.startswith("tau["))
    conns = connections(n, ("x", "z"))
    lines = ['#include <stdio.h>', '#include <stdlib.h>', '#include <stdarg.h>', '#include "fmi2FunctionTypes.h"', ""]
    for mid in IDS:
        for f in FUNCTIONS:
            lines.append(f"extern fmi2{f}TYPE {mid}_fmi2{f};")
    lines += ["", "typedef struct {"] + [f"    fmi2{f}TYPE *{f};" for f in FUNCTIONS] + \
             ["    const char *guid;", "} Api;", ""]
    for mid in IDS:
        md = built[mid][1]
        lines.append(f"static const Api api_{mid} = {{" + ", ".join(f"{mid}_fmi2{f}" for f in FUNCTIONS)
                     + f', "{md.guid}"}};')
    lines += [
        "",
        "static void logger(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status,",
        "                   fmi2String category, fmi2String message, ...)",
        "{",
        "    va_list ap; (void)env;",
        "    fprintf(stderr, \"[%s %d %s] \", name, (int)status, category);",
        "    va_start(ap, message); vfprintf(stderr, message, ap); va_end(ap);",
        "    fputc('\\n', stderr);",
        "}",
        "static const fmi2CallbackFunctions cb = {logger, calloc, free, NULL, NULL};",
        "#define CHECK(call) do { if ((call) != fmi2OK) { fprintf(stderr, \"failed: %s\\n\", #call); exit(2); } } while (0)",
        "",
        "static fmi2Component start(const Api *a, const char *name)",
        "{",
        "    fmi2Component c = a->Instantiate(name, fmi2CoSimulation, a->guid, \"\", &cb, fmi2False, fmi2False);",
        "    if (c == NULL) { fprintf(stderr, \"instantiate %s failed\\n\", name); exit(2); }",
        "    CHECK(a->SetupExperiment(c, fmi2False, 0.0, 0.0, fmi2False, 0.0));",
        "    CHECK(a->EnterInitializationMode(c));",
        "    CHECK(a->ExitInitializationMode(c));",
        "    return c;",
        "}",
        "",
        "static void print(const Api *a, fmi2Component c, const fmi2ValueReference *vr, size_t n)",
        "{",
        "    double v[64]; size_t i;",
        "    CHECK(a->GetReal(c, vr, n, v));",
        "    for (i = 0; i < n; i++) printf(\" %.17g\", v[i]);",
        "}",
        "",
        "int main(void)",
        "{",
        "    int k, s;",
    ]
    for sys_name, ctrl in SYSTEMS:
        comp = {**COMPONENT, "controller": ctrl}
        lines.append(f"    fmi2Component {sys_name}_c[3];")
    body = []
    for sys_name, ctrl in SYSTEMS:
        comp = {**COMPONENT, "controller": ctrl}
        idx = {"trajectory": 0, "controller": 1, "plant": 2}
        body.append(f"    {sys_name}_c[0] = start(&api_{comp['trajectory']}, \"{sys_name}.trajectory\");")
        body.append(f"    {sys_name}_c[1] = start(&api_{ctrl}, \"{sys_name}.controller\");")
        body.append(f"    {sys_name}_c[2] = start(&api_{comp['plant']}, \"{sys_name}.plant\");")
    body.append("    for (k = 0; k < %d; k++) {" % N_STEPS)
    body.append("        double t = k * %r, v;" % H)
    for sys_name, ctrl in SYSTEMS:
        comp = {**COMPONENT, "controller": ctrl}
        idx = {"trajectory": 0, "controller": 1, "plant": 2}
        for a, ac, b, bc in conns:
            va, vb = vr_of(built[comp[a]][1])[ac], vr_of(built[comp[b]][1])[bc]
            body.append(f"        {{ fmi2ValueReference ra = {va}u, rb = {vb}u;")
            body.append(f"          CHECK(api_{comp[a]}.GetReal({sys_name}_c[{idx[a]}], &ra, 1, &v));")
            body.append(f"          CHECK(api_{comp[b]}.SetReal({sys_name}_c[{idx[b]}], &rb, 1, &v)); }}")
        for role in ("controller", "plant"):
            outs = outputs_of(built[comp[role]][1])
            body.append(f"        {{ static const fmi2ValueReference r[] = {{{', '.join(map(str, outs))}}};")
            body.append(f"          print(&api_{comp[role]}, {sys_name}_c[{idx[role]}], r, {len(outs)}); }}")
        for role in ("trajectory", "controller", "plant"):
            body.append(f"        CHECK(api_{comp[role]}.DoStep({sys_name}_c[{idx[role]}], t, {H!r}, fmi2True));")
    body.append("        printf(\"\\n\");")
    body.append("    }")
    for sys_name, ctrl in SYSTEMS:
        comp = {**COMPONENT, "controller": ctrl}
        for i, role in enumerate(("trajectory", "controller", "plant")):
            body.append(f"    CHECK(api_{comp[role]}.Terminate({sys_name}_c[{i}]));")
            body.append(f"    api_{comp[role]}.FreeInstance({sys_name}_c[{i}]);")
    body += ["    (void)s;", "    return 0;", "}", ""]
    return "\n".join(lines + body)


def python_master(built) -> np.ndarray:
    """The same master over the shared libraries (fmpy FMU2Slave, its default callbacks)."""
    from fmpy.fmi1 import printLogMessage
    live_logger_proxy(printLogMessage)   # see test_fmu_wrapper.live_logger_proxy
    n = sum(1 for v in built["rnsfmu_plant"][1].modelVariables if v.name.startswith("tau["))
    conns = connections(n, ("x", "z"))
    slaves = {}
    for sys_name, ctrl in SYSTEMS:
        comp = {**COMPONENT, "controller": ctrl}
        for role, mid in comp.items():
            d, md = built[mid]
            f = FMU2Slave(guid=md.guid, unzipDirectory=str(d), modelIdentifier=mid,
                          instanceName=f"{sys_name}.{role}")
            f.instantiate()
            f.setupExperiment(startTime=0.0)
            f.enterInitializationMode()
            f.exitInitializationMode()
            slaves[sys_name, role] = (f, md)
    rows = []
    for k in range(N_STEPS):
        t, row = k * H, []
        for sys_name, _ in SYSTEMS:
            for a, ac, b, bc in conns:
                fa, ma = slaves[sys_name, a]
                fb, mb = slaves[sys_name, b]
                fb.setReal([vr_of(mb)[bc]], fa.getReal([vr_of(ma)[ac]]))
            for role in ("controller", "plant"):
                f, md = slaves[sys_name, role]
                row += f.getReal(outputs_of(md))
            for role in ("trajectory", "controller", "plant"):
                slaves[sys_name, role][0].doStep(t, H)
        rows.append(row)
    for f, _ in slaves.values():
        f.terminate()
        f.freeInstance()
    return np.array(rows)


def test_shipped_headers_are_standard(built):
    std = builder.fmi_header_dir()
    for mid, (d, _) in built.items():
        for h in builder.FMI_HEADERS:
            assert (d / "sources" / h).read_bytes() == (std / h).read_bytes()
        text = (d / "sources" / "fmi2Functions.h").read_text()
        assert "fmi2PasteB(FMI2_FUNCTION_PREFIX, name)" in text and "changed to add no prefix" not in text


def test_four_source_fmus_in_one_program(built, tmp_path):
    objs = []
    for mid in IDS:
        obj = compile_fmu(built[mid][0] / "sources", tmp_path / mid)
        # every global symbol defined by the FMU's objects carries its model identifier
        for o in obj:
            out = _run(["nm", "-g", "--defined-only", o], "nm").stdout if shutil.which("nm") else ""
            names = [ln.split()[-1] for ln in out.splitlines() if ln.strip() and not ln.endswith(":")]
            assert names and all(x.startswith(f"{mid}_") for x in names), (o.name, names[:10])
        objs += obj
    main = tmp_path / "master.c"
    main.write_text(master_c(built))
    hdr = built[IDS[0]][0] / "sources"
    exe = tmp_path / "master"
    _run([CC, "-std=c99", "-Wall", "-Wextra", "-Werror", "-O2", "-I", hdr, main, *objs, "-lm", "-o", exe],
         "linking the four FMUs")
    r = _run([exe], "master")
    assert r.stderr == "", r.stderr
    got = np.array([[float(x) for x in ln.split()] for ln in r.stdout.splitlines()])
    ref = python_master(built)
    assert got.shape == ref.shape == (N_STEPS, got.shape[1]) and got.shape[1] > 40
    assert np.all(np.isfinite(got))
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-12)
    # the run is not trivial: the arm moves and the controllers differ
    assert np.ptp(got[:, 0]) > 0 and not np.allclose(got[:, :3], got[:, got.shape[1] // 2:][:, :3])


def test_without_the_prefix_they_clash(built, tmp_path):
    objs = []
    for mid in ("rnsfmu_trajectory", "rnsfmu_plant"):
        objs += compile_fmu(built[mid][0] / "sources", tmp_path / mid, prefix=False)
    main = tmp_path / "main.c"
    main.write_text("int main(void) { return 0; }\n")
    r = _run([CC, main, *objs, "-lm", "-o", tmp_path / "clash"], "link", ok=False)
    assert r.returncode != 0 and "fmi2Instantiate" in r.stderr
