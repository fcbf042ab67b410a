"""Where the generated code keeps its intermediate values (issue 21 item 1, fmu_src/codegen.py codegen_options): the
FMUs' CasADi functions in local variables (fast to compile and to run; the values are the same, which
tests/test_build_identity.py and tests/test_panda_outputs.py check), the embedded export in the caller's work
struct (avoid_stack)."""
from __future__ import annotations

import re

from rnsfmu.fmu import codegen
from rnsfmu.fmu.models import all_specs

WORK_STORE = re.compile(r"^\s*w\[\d+\]\s*=", re.M)        # an SX intermediate stored in the caller's work array


def _bodies(text: str) -> dict[str, str]:
    """{static function name: body} of a CasADi-generated C file."""
    out, name, lines = {}, None, []
    for line in text.split("\n"):
        m = re.match(r"static int (\w+)\(const casadi_real\*\* arg", line)
        if m:
            name, lines = m.group(1), []
        elif name and line == "}":
            out[name] = "\n".join(lines)
            name = None
        elif name:
            lines.append(line)
    return out


def test_fmu_functions_keep_their_work_in_locals(tmp_path):
    spec = next(s for s in all_specs() if s.model_identifier == "rnsfmu_rns_controller")
    fns = codegen.entry_functions(spec)
    assert fns["output"].is_a("SXFunction")
    c_files, _ = codegen.generate_casadi(spec, fns, tmp_path)
    bodies = _bodies((tmp_path / c_files[0]).read_text())
    assert bodies, "no generated function found"
    for name, body in bodies.items():
        assert not WORK_STORE.search(body), f"{name} stores its intermediates in w[]"
    assert any("casadi_real a" in body for body in bodies.values())
    assert codegen.codegen_options("m")["avoid_stack"] is False


def test_the_embedded_export_keeps_its_work_in_the_callers_memory(tmp_path):
    import numpy as np
    from rnsfmu.fmu.export_c import export_spatial_c, law_prefix
    from rnsfmu.fmu.spatial_models import arm_specs
    from rnsfmu.plant.arms import arm_description
    assert codegen.codegen_options("m", work_in_memory=True)["avoid_stack"] is True
    spec = next(s for s in arm_specs(arm_description("panda")) if s.model_identifier.endswith("_os_controller"))
    export_spatial_c(spec, tmp_path, "panda", "os", np.array([float(v.start) for v in spec.parameters]))
    bodies = _bodies((tmp_path / f"{law_prefix('panda', 'os')}_casadi.c").read_text())
    assert bodies and all(WORK_STORE.search(b) for b in bodies.values() if "casadi_real a" in b or "w[" in b)
    assert not any("casadi_real a" in b for b in bodies.values())
