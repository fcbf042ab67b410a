"""How the project's FMUs connect in its systems, by connector names: the one list of connections the SSP systems
(``rnsfmu.families.planar.system``, ``rnsfmu.families.spatial.system``, the flexible base's and the sensors' variants of them) pack
and the FMUs' documentation (``docs.study_wiring``) describes.

A connection is (start element, start connector, end element, end connector); the elements are the systems'
components (``trajectory``/``path``, ``controller``, ``plant``), the connectors the variables of the FMUs of
``models.py`` and ``spatial_models.py``. Nothing here knows a scenario: ``n`` is the arm's number of joints,
``axes`` the plane of a planar arm."""
from __future__ import annotations

Connection = tuple[str, str, str, str]
XYZ = "xyz"


def planar_connections(n: int, axes=("x", "z")) -> list[Connection]:
    """The planar system: trajectory x_des, v_des, a_des, f_des -> controller; plant theta[k], theta_dot[k],
    f_normal (-> f_meas), base_force_* -> controller; controller tau[k] -> plant."""
    c = [("trajectory", r, "controller", r) for r in ("x_des", "v_des", "a_des", "f_des")]
    c += [("plant", f"{q}[{k}]", "controller", f"{q}[{k}]") for q in ("theta", "theta_dot") for k in range(1, n + 1)]
    c += [("plant", "f_normal", "controller", "f_meas")]
    c += [("plant", f"base_force_{a}", "controller", f"base_force_{a}") for a in axes]
    c += [("controller", f"tau[{k}]", "plant", f"tau[{k}]") for k in range(1, n + 1)]
    return c


def spatial_connections(n: int) -> list[Connection]:
    """The spatial system: path p_des_*, v_des_*, a_des_*, f_des -> controller; plant theta[k], theta_dot[k],
    f_normal (-> f_meas), base_force_*, base_moment_* -> controller; controller tau[k] -> plant."""
    c = [("path", f"{r}_{a}", "controller", f"{r}_{a}") for r in ("p_des", "v_des", "a_des") for a in XYZ]
    c += [("path", "f_des", "controller", "f_des")]
    c += [("plant", f"{q}[{k}]", "controller", f"{q}[{k}]") for q in ("theta", "theta_dot") for k in range(1, n + 1)]
    c += [("plant", "f_normal", "controller", "f_meas")]
    c += [("plant", f"base_{w}_{a}", "controller", f"base_{w}_{a}") for w in ("force", "moment") for a in XYZ]
    c += [("controller", f"tau[{k}]", "plant", f"tau[{k}]") for k in range(1, n + 1)]
    return c
