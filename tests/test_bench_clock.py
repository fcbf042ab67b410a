"""rnsfmu bench's one-evaluation rows (issue 21 items 2-3): timed in the CPU time of the timing thread (a shared
machine's waiting for a core is not counted, so the rows of one run can be compared as ratios), and the C harness
runs the code the FMUs run (their code generation options)."""
from __future__ import annotations

import time

import casadi as ca
import numpy as np

from rnsfmu import bench
from rnsfmu.fmu import codegen


def test_python_rows_count_cpu_time_not_waiting():
    samples = bench._timeit(lambda: time.sleep(0.002), 5, 2, budget=0.05)
    assert len(samples) == 2 and max(samples) < 1000.0, samples       # 2000 us of sleep per call on a wall clock


def test_c_programs_time_the_thread_cpu_clock():
    for src in (bench.HARNESS, bench.PIN_CPP):
        assert "CLOCK_THREAD_CPUTIME_ID" in src and "CLOCK_MONOTONIC" not in src


def test_c_harness_runs_the_fmus_generated_code(tmp_path):
    x = ca.SX.sym("x", 3)
    y = ca.vertcat(ca.sin(x[0]) * x[1], ca.sqrt(x[2] * x[2] + 1), x[0] / (1 + x[1] ** 2))
    f = ca.Function("bench_probe", [x], [y], {"cse": True})
    times, out = bench.c_harness(f, [np.array([0.3, -1.2, 2.0])], 100, 2, tmp_path)
    assert len(times) == 2 and np.array_equal(out, np.array(f([0.3, -1.2, 2.0])).ravel())
    text = (tmp_path / "bench_probe_gen.c").read_text()
    assert "casadi_real a0" in text                       # intermediates in locals, as the FMUs have them
    ref = tmp_path / "ref"
    ref.mkdir()
    gen = ca.CodeGenerator("bench_probe_gen.c", codegen.codegen_options("bench_probe"))
    gen.add(f)
    gen.generate(str(ref) + "/")
    assert text == (ref / "bench_probe_gen.c").read_text()
