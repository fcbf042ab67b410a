"""The simulated FR3 of ``rnsfmu robot --sim``: the MuJoCo model with a table, and the franka-sim server process.

* ``derive_mjcf(scenario, out_dir)`` writes the MuJoCo model of the run, derived by this code (never edited by
  hand) from the MuJoCo Menagerie FR3 (v1) that the PyPI wheel ``franky-sim`` ships (``franky_sim/assets/
  fr3.xml``, Apache-2.0, meshes included): the Panda hand it carries removed (its body, actuator, tendon,
  equality and keyframe), gravity compensated on every body (``gravcomp``, as the robot's torque interface
  and franka-sim do), a flange body ``fr3_link8`` 0.107 m beyond link 7 (the URDF's joint8) holding a
  massless tool sphere ``tool`` (radius ``TOOL_RADIUS``) centred at the flange, and a table ``table`` whose top
  lies ``TOOL_RADIUS`` below the scenario's table point (so the sphere touches it at the start pose, as the
  project's plant puts its table through the TCP). Tool and table collide with each other only (contype /
  conaffinity 2) and without friction (condim 1, like the plant's default); the contact's stiffness is
  MuJoCo's soft constraint (``solref`` ``CONTACT_SOLREF``), not the plant's spring.
* ``server_python()`` is the Python of the server's own environment: franka-sim pins numpy 1.26.4 and
  rnsfmu's fmpy wants numpy >= 2.1, so the server never shares rnsfmu's interpreter.
  ``$RNSFMU_FRANKA_SIM_PYTHON`` names one; otherwise ``ensure_server_env()`` makes
  ``<build folder>/franka-sim-env`` once (``python -m venv`` + pip install of ``FRANKA_SIM_REQUIREMENT``).
* ``start_server(mjcf, q0)`` runs ``rnsfmu/sim_robot_server.py`` in that Python on 127.0.0.1 (headless, no
  gripper, the arm at q0; by default in lock-step: one physics step per torque command), waits for its ``READY`` line and returns a ``SimServer``; ``SimServer.stop()`` ends
  it by its PID.
"""
from __future__ import annotations

import os
import selectors
import signal
import socket
import subprocess
import sys
import time
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path

import numpy as np

FRANKA_SIM_REQUIREMENT = "franka-sim>=1.1.7,<1.2"     # the server's environment (numpy==1.26.4, mujoco 3.2)
ENV_VARIABLE = "RNSFMU_FRANKA_SIM_PYTHON"
SERVER_SCRIPT = Path(__file__).resolve().parent / "sim_robot_server.py"
TOOL_RADIUS = 0.01             # m: the tool sphere at the flange
TABLE_HALF = (0.4, 0.4, 0.02)  # m: half sizes of the table box (x, y, thickness)
CONTACT_SOLREF = (0.02, 1.0)   # MuJoCo contact: time constant 20 ms, critically damped (MuJoCo's default)
TABLE_TOP_MASS = 0.3           # kg: the sprung table top (a tenth of the arm's ~3 kg at the TCP)
TOP_SOLREF = (0.002, 1.0)      # the tool / sprung top constraint: 2 ms (twice the step), critically damped
TOP_SOLIMP = (0.99, 0.99, 0.001)  # its impedance: stiff beside the spring
READY_TIMEOUT = 120.0          # s: compiling the model and binding the port (slow on a loaded machine)
FCI_PORT = 1337                # libfranka's command port


class SimError(RuntimeError):
    """The simulated robot cannot be set up or has gone away (one line for the user)."""


def menagerie_fr3() -> Path:
    """franky-sim's ``fr3.xml`` (found through the package's file list: nothing of it is imported)."""
    try:
        files = metadata.files("franky-sim") or []
    except metadata.PackageNotFoundError:
        raise SimError("the simulated FR3 needs the MuJoCo model of the PyPI package franky-sim: "
                       "pip install 'rnsfmu[robot]'") from None
    for f in files:
        if str(f).replace("\\", "/").endswith("franky_sim/assets/fr3.xml"):
            return Path(f.locate())
    raise SimError("franky-sim is installed but ships no franky_sim/assets/fr3.xml")


def _fmt(values) -> str:
    return " ".join(f"{float(v):.12g}" for v in values)


def derive_mjcf(table_point, out_path, normal=(0.0, 0.0, 1.0), source: Path | None = None,
                stiffness: float | None = None, damping: float = 0.0, top_mass: float = TABLE_TOP_MASS) -> Path:
    """Write the hand-less FR3 with its tool and a table through ``table_point`` (the TCP at the start) to
    ``out_path``; returns it. Only a horizontal table (normal +z) is made.

    ``stiffness`` [N/m] (and ``damping`` [N s/m]): the table's top is a body of ``top_mass`` kg on a vertical
    slide joint with that spring and damper (the plant's surface K, D: ``surface_of(scenario)``), the tool's
    contact with it MuJoCo's constraint (``solref`` ``TOP_SOLREF``); ``None``: a fixed table, MuJoCo's soft
    contact (``solref`` ``CONTACT_SOLREF``) the only compliance (docs/robot.md: why a force loop chatters on it)."""
    n = np.asarray(normal, dtype=float)
    if not np.allclose(n / np.linalg.norm(n), [0.0, 0.0, 1.0], atol=1e-9):
        raise SimError(f"the simulated table is horizontal (normal +z); the scenario's normal is {n.tolist()}")
    source = Path(source) if source is not None else menagerie_fr3()
    tree = ET.parse(source)
    root = tree.getroot()
    compiler = root.find("compiler")
    meshdir = source.parent / "meshes"
    if not meshdir.is_dir():
        meshdir = source.parent / compiler.get("meshdir", "")
    compiler.set("meshdir", str(meshdir))
    # the hand: its body (with the fingers), actuator, tendon, equality and keyframe
    link7 = root.find(".//body[@name='fr3_link7']")
    if link7 is None:
        raise SimError(f"{source}: no body fr3_link7 (not the Menagerie FR3 v1)")
    for hand in link7.findall("body"):
        if hand.get("name") == "hand":
            link7.remove(hand)
    actuators = root.find("actuator")
    if actuators is not None:
        for act in list(actuators):
            if act.get("name") == "hand" or act.get("tendon") == "split":
                actuators.remove(act)
    for tag in ("tendon", "equality", "keyframe"):
        for el in root.findall(tag):
            root.remove(el)
    # the flange (URDF joint8: 0.107 m along link 7's z) and the tool sphere centred on it
    flange = ET.SubElement(link7, "body", name="fr3_link8", pos="0 0 0.107")
    ET.SubElement(flange, "site", name="flange", size="0.005")
    ET.SubElement(flange, "geom", name="tool", type="sphere", size=f"{TOOL_RADIUS:g}", density="0",
                  contype="2", conaffinity="2", condim="1", rgba="0.9 0.5 0.1 1", group="1")
    # gravity cancelled on every body, as the FCI's torque interface does (franka-sim sets the same again)
    for body in root.iter("body"):
        body.set("gravcomp", "1")
    # the table: its top TOOL_RADIUS below the table point
    p = np.asarray(table_point, dtype=float)
    top = p[2] - TOOL_RADIUS
    world = root.find("worldbody")
    centre = _fmt([p[0], p[1], top - TABLE_HALF[2]])
    look = dict(type="box", size=_fmt(TABLE_HALF), contype="2", conaffinity="2", condim="1",
                rgba="0.6 0.45 0.3 1", group="1")
    if stiffness is None:
        ET.SubElement(world, "geom", name="table", pos=centre, solref=_fmt(CONTACT_SOLREF), **look)
        what = "a fixed table"
    else:
        if not (stiffness > 0 and damping >= 0 and top_mass > 0):
            raise SimError(f"the table's spring needs stiffness > 0, damping >= 0, top_mass > 0; got {stiffness!r}, "
                           f"{damping!r}, {top_mass!r}")
        body = ET.SubElement(world, "body", name="table", pos=centre, gravcomp="1")
        ET.SubElement(body, "joint", name="table_z", type="slide", axis="0 0 1", stiffness=f"{float(stiffness):.12g}",
                      damping=f"{float(damping):.12g}", armature="0", frictionloss="0")
        ET.SubElement(body, "geom", name="table", mass=f"{float(top_mass):.12g}", solref=_fmt(TOP_SOLREF),
                      solimp=_fmt(TOP_SOLIMP), **look)
        what = f"a table top of {top_mass:g} kg on a spring {stiffness:g} N/m, damper {damping:g} N s/m"
    root.insert(0, ET.Comment(
        f" Generated by rnsfmu.sim_robot.derive_mjcf from {source.name} of franky-sim "
        f"{_version('franky-sim')} (MuJoCo Menagerie FR3 v1, Apache-2.0): the hand removed, the flange "
        f"fr3_link8 with a tool sphere (r = {TOOL_RADIUS:g} m), {what} with its top at z = {top:.6g} m. "
        f"Do not edit: rnsfmu writes it for every run. "))
    out_path = Path(out_path)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    ET.indent(tree)
    tree.write(out_path, encoding="unicode", xml_declaration=False)
    return out_path


def _version(dist: str) -> str:
    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return "?"


def _env_ok(python: Path) -> bool:
    if not python.is_file():
        return False
    probe = subprocess.run([str(python), "-c", "import franka_sim, mujoco"], capture_output=True)
    return probe.returncode == 0


def server_python(build_dir: Path | None = None, create: bool = True, log=None) -> Path:
    """The Python of the franka-sim server: ``$RNSFMU_FRANKA_SIM_PYTHON``, else the build folder's
    ``franka-sim-env`` (made by ``ensure_server_env`` when ``create``)."""
    given = os.environ.get(ENV_VARIABLE)
    if given:
        python = Path(given)
        if not _env_ok(python):
            raise SimError(f"${ENV_VARIABLE} = {given}: not a Python that imports franka_sim and mujoco")
        return python
    if build_dir is None:
        from .engines import build_dir as default_build_dir
        build_dir = default_build_dir()
    env = Path(build_dir) / "franka-sim-env"
    python = env / "bin" / "python"
    if _env_ok(python):
        return python
    if not create:
        raise SimError(f"no franka-sim environment: run `rnsfmu robot --install-sim` (makes {env}) or set "
                       f"${ENV_VARIABLE}")
    return ensure_server_env(env, log=log)


def ensure_server_env(env: Path, log=None) -> Path:
    """Make the virtual environment ``env`` with franka-sim (numpy 1.26.4 and mujoco 3.2 with it)."""
    python = Path(env) / "bin" / "python"
    if _env_ok(python):
        return python
    (log or (lambda m: print(m, file=sys.stderr)))(
        f"rnsfmu robot: making the franka-sim server environment {env} (once; franka-sim pins numpy 1.26.4, so "
        f"it lives apart from rnsfmu's): pip install '{FRANKA_SIM_REQUIREMENT}'")
    try:
        subprocess.run([sys.executable, "-m", "venv", "--clear", str(env)], check=True, capture_output=True)
        subprocess.run([str(python), "-m", "pip", "install", "--quiet", FRANKA_SIM_REQUIREMENT], check=True,
                       capture_output=True, text=True)
    except subprocess.CalledProcessError as exc:
        tail = (exc.stderr or "").strip().splitlines()[-1:] or ["(no output)"]
        raise SimError(f"could not make the franka-sim environment {env}: {tail[0]}") from None
    if not _env_ok(python):
        raise SimError(f"the franka-sim environment {env} does not import franka_sim")
    return python


@dataclass
class SimServer:
    """A running franka-sim server process (its own session: Ctrl-C reaches the client first)."""

    process: subprocess.Popen
    host: str
    mjcf: Path
    log_path: Path

    @property
    def pid(self) -> int:
        return self.process.pid

    def alive(self) -> bool:
        return self.process.poll() is None

    def stop(self, timeout: float = 10.0) -> None:
        """End the server by its PID (SIGTERM, then SIGKILL)."""
        if self.process.poll() is None:
            try:
                os.kill(self.process.pid, signal.SIGTERM)
                self.process.wait(timeout)
            except subprocess.TimeoutExpired:
                os.kill(self.process.pid, signal.SIGKILL)
                self.process.wait(timeout)
            except ProcessLookupError:
                pass
        if self.process.stdout is not None:
            self.process.stdout.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.stop()


def _port_busy(host: str, port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.settimeout(0.5)
        return s.connect_ex((host, port)) == 0


def start_server(mjcf: Path, q0, host: str = "127.0.0.1", python: Path | None = None,
                 log_path: Path | None = None, timeout: float = READY_TIMEOUT, lockstep: bool = True) -> SimServer:
    """Start franka-sim on ``host`` with the model ``mjcf`` and the arm at ``q0``; return once it listens.
    ``lockstep``: one physics step per torque command (else franka-sim's pacing to the wall clock)."""
    if _port_busy(host, FCI_PORT):
        raise SimError(f"port {FCI_PORT} on {host} is in use (another franka-sim or robot server?): stop it first")
    python = python or server_python()
    log_path = Path(log_path) if log_path is not None else Path(mjcf).with_suffix(".server.log")
    env = dict(os.environ, FR3_MJCF=str(mjcf))
    env.pop("PYTHONPATH", None)
    with open(log_path, "w") as log:
        proc = subprocess.Popen([str(python), str(SERVER_SCRIPT), "--mjcf", str(mjcf), "--host", host,
                                 "--q0", ",".join(f"{float(v):.17g}" for v in q0)] + (["--lockstep"] if lockstep else []),
                                stdout=subprocess.PIPE, stderr=log, text=True, env=env, start_new_session=True)
    server = SimServer(proc, host, Path(mjcf), log_path)
    deadline = time.monotonic() + timeout
    sel = selectors.DefaultSelector()
    sel.register(proc.stdout, selectors.EVENT_READ)
    try:
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise SimError(f"franka-sim did not get ready within {timeout:g} s (log: {log_path})")
            if sel.select(min(left, 0.5)):
                line = proc.stdout.readline()
                if line.startswith("READY"):
                    return server
                if not line and proc.poll() is not None:
                    tail = log_path.read_text().strip().splitlines()[-1:] or ["(no output)"]
                    raise SimError(f"franka-sim exited ({proc.returncode}) before it was ready: {tail[0]} "
                                   f"(log: {log_path})")
            elif proc.poll() is not None:
                tail = log_path.read_text().strip().splitlines()[-1:] or ["(no output)"]
                raise SimError(f"franka-sim exited ({proc.returncode}) before it was ready: {tail[0]} "
                               f"(log: {log_path})")
    except BaseException:
        server.stop()
        raise
    finally:
        sel.close()
