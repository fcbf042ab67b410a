"""RNS-C's options and damped inverses are conditional calls (issue 21 item 1, controller/staging.py): the branches
that are off are not computed. Their values on every branch: tests/test_panda_outputs.py."""
from __future__ import annotations

import casadi as ca

from rnsfmu.controller import staging
from rnsfmu.controller import spatial
from rnsfmu.controller.spatial import SpatialController

# the pieces the default parameters run: consistent F_B (fb_mode 0), M_Al^+ (dyn_consistent 0), undamped
DEFAULT_PATH = ("rns_spatial_core", "rns_dyn_inverse_off", "rns_null_off", "rns_consistent_pre",
                "rns_consistent_x_off", "rns_consistent_post")


def _law_and_pieces(monkeypatch):
    sizes = {}
    lift = staging.lift

    def recording(name, fn, args, sx=True):
        f = lift(name, fn, args, sx)
        sizes[name] = f.n_instructions() if sx else 0
        return f
    monkeypatch.setattr(staging, "lift", recording)
    return SpatialController(spatial._panda_arm(), "rns").function(), sizes


def test_the_default_branch_runs_a_fraction_of_the_law(monkeypatch, record):
    law, sizes = _law_and_pieces(monkeypatch)
    assert law.is_a("MXFunction") and {"rns_dyn_inverse", "rns_fb_mode", "rns_null"} <= set(law.get_function())
    assert all(law.get_function(n).class_name() == "Switch" for n in ("rns_dyn_inverse", "rns_fb_mode", "rns_null"))
    default = sum(sizes[n] for n in DEFAULT_PATH)
    everything = law.expand().n_instructions()            # one SX graph: every branch computed
    record("RNS-C instructions", {"default branch": default, "all branches (SX)": everything})
    assert default < 0.92 * everything, (default, everything)
    off = sum(v for k, v in sizes.items() if k not in DEFAULT_PATH)
    assert off > 0.15 * everything                         # what the default parameters no longer compute


def test_the_generated_c_branches(tmp_path):
    law = SpatialController(spatial._panda_arm(), "rns").function()
    gen = ca.CodeGenerator("law.c")
    gen.add(law)
    gen.generate(str(tmp_path) + "/")
    text = (tmp_path / "law.c").read_text()
    assert text.count("if (arg[0] ? casadi_to_int(*arg[0]) : 0) {") >= 6       # one per switch
