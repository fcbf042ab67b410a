"""Shared fixtures: the project's FMUs, built once per test session into build/fmus (skipped when up to date).

The CLI's build folder (``rnsfmu.engines.build_dir``: --build-dir, else $RNSFMU_BUILD_DIR, else the user cache) is
the repository's build/ in every test, so the commands the tests run reuse these FMUs (and so does .ci/run's
``rnsfmu build``).

The ``slow`` marker (registered in pyproject.toml): a test that compiles FMUs other than the four planar linux64 ones
(the Panda's, other arms', cross-compiled, FMI 3.0, sanitizer builds) or takes more than 20 s. ``pytest -q`` (the
README's command) deselects them; ``pytest --runslow`` runs everything, ``pytest -m slow`` only them (any ``-m``
given replaces the default), and a slow test named by its node id (``file.py::test``) runs.

The suite runs on pytest-xdist workers (pyproject.toml's addopts: one per core up to 4, a test file at a time on
one worker): each worker builds what its tests need into build/ (the builder's lock and content hash make the
second one wait and reuse), and the session fixtures run once per worker. ``-n 0`` runs in this process."""
import os
from collections import defaultdict
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
FMU_DIR = ROOT / "build" / "fmus"
os.environ["RNSFMU_BUILD_DIR"] = str(ROOT / "build")


@pytest.fixture(scope="session")
def fmus() -> dict:
    """model identifier -> path of the .fmu, for the plant, both controllers and the trajectory."""
    from rnsfmu.fmu.models import build_all
    return build_all(FMU_DIR)


@pytest.fixture
def record():
    """Print measured worst values (shown with ``pytest -n 0 -s``: in this process, uncaptured)."""
    def _record(title, values):
        print(f"\n[{title}] " + ", ".join(f"{k}: {v:.3g}" for k, v in values.items()))
    return _record


def pytest_addoption(parser):
    parser.addoption("--long", action="store_true", default=False,
                     help="long mode: thousands of fuzzer sequences per FMU (tests/test_fuzz.py)")
    parser.addoption("--runslow", action="store_true", default=False,
                     help="also run the tests marked slow (deselected by default; .ci/run runs them)")
    parser.addoption("--cpu-durations", type=int, default=None, metavar="N",
                     help="print the N tests that took the most CPU time (this process and its reaped children: "
                          "gcc, sweep workers; setup included, so a fixture's build counts to its first test) and "
                          "the CPU time per file; unlike --durations' wall time, a loaded machine barely changes it")
    parser.addoption("--cpu-log", default=None, metavar="FILE",
                     help="append 'CPU seconds, node id' of each test to FILE as it finishes (a long run stopped "
                          "half-way keeps what it measured)")


def _slow_selected(config) -> bool:
    """Whether the slow tests stay in: --runslow, or a -m expression of the user's own (it decides)."""
    return bool(config.getoption("--runslow") or config.getoption("markexpr", ""))


def pytest_collection_modifyitems(config, items):
    """Deselect the slow tests unless asked for (see the module docstring); one named by node id stays."""
    if _slow_selected(config):
        return
    named = {a.split("[")[0] for a in config.args if "::" in a}
    keep, slow = [], []
    for item in items:
        wanted = item.nodeid.split("[")[0] in named or any(item.nodeid.endswith(a) for a in named)
        (slow if item.get_closest_marker("slow") and not wanted else keep).append(item)
    if slow:
        config.hook.pytest_deselected(items=slow)
        items[:] = keep
        config._rnsfmu_slow_deselected = len(slow)
        if _is_worker(config):
            config.workeroutput["slow_deselected"] = len(slow)


_CPU = pytest.StashKey[dict]()     # test node id -> CPU seconds (--cpu-durations), in the process that reports


def _cpu_seconds() -> float:
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system


def _is_worker(config) -> bool:
    """Whether this process is a pytest-xdist worker (the controller reports; workers run the tests)."""
    return hasattr(config, "workerinput")


_CPU_START = pytest.StashKey[float]()     # the process's CPU seconds when the test's setup began
_CONFIG: dict = {}                         # "config": this session's config (pytest_runtest_logreport has none)


def pytest_configure(config):
    _CONFIG["config"] = config


@pytest.hookimpl(tryfirst=True)
def pytest_runtest_setup(item):
    item.stash[_CPU_START] = _cpu_seconds()


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    """Each test's CPU time (setup, call, teardown, in the process that ran it) rides on its teardown report, so
    the reporting process (xdist's controller, or this one) can sum it for --cpu-durations and --cpu-log."""
    outcome = yield
    if call.when == "teardown" and _CPU_START in item.stash:
        outcome.get_result().user_properties.append(("cpu_seconds", _cpu_seconds() - item.stash[_CPU_START]))


def pytest_runtest_logreport(report):
    """The reporting process records each test's CPU time (--cpu-durations) and appends it to --cpu-log."""
    config = _CONFIG.get("config")
    if report.when != "teardown" or config is None or _is_worker(config):
        return
    for key, seconds in report.user_properties:
        if key != "cpu_seconds":
            continue
        if config.getoption("--cpu-durations") is not None:
            config.stash.setdefault(_CPU, {})[report.nodeid] = seconds
        log = config.getoption("--cpu-log")
        if log:
            with open(log, "a") as fh:
                fh.write(f"{seconds:.2f} {report.nodeid}\n")


@pytest.hookimpl(optionalhook=True)
def pytest_testnodedown(node, error):
    """xdist's controller: the slow tests a worker deselected (every worker collects the same set)."""
    n = getattr(node, "workeroutput", {}).get("slow_deselected", 0)
    if n:
        node.config._rnsfmu_slow_deselected = n


def _write_cpu_durations(terminalreporter, config):
    cpu = config.stash.get(_CPU, {})
    n = config.getoption("--cpu-durations")
    if n is None or not cpu:
        return
    w = terminalreporter.write_line
    terminalreporter.write_sep("=", f"CPU time: {sum(cpu.values()):.1f} s in {len(cpu)} tests")
    per_file = defaultdict(float)
    for nodeid, t in cpu.items():
        per_file[nodeid.split("::")[0]] += t
    for f, t in sorted(per_file.items(), key=lambda kv: -kv[1]):
        w(f"{t:9.1f} s  {f}")
    terminalreporter.write_sep("-", f"the {min(n, len(cpu)) if n else len(cpu)} tests with the most CPU time")
    for nodeid, t in sorted(cpu.items(), key=lambda kv: -kv[1])[:n or None]:
        w(f"{t:9.1f} s  {nodeid}")


def pytest_terminal_summary(terminalreporter, config):
    _write_cpu_durations(terminalreporter, config)
    n = getattr(config, "_rnsfmu_slow_deselected", 0)
    if n:
        terminalreporter.write_line(f"{n} slow tests deselected (FMU compiles beyond the planar linux64 ones, "
                                    f"cross, sanitizers): pytest --runslow runs them too, pytest -m slow alone")


@pytest.fixture(scope="session")
def long_mode(request) -> bool:
    """True under ``pytest --long``."""
    return bool(request.config.getoption("--long"))
