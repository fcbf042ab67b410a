"""``documentation/index.html`` of one FMU, generated from its :class:`FmuSpec`.

What a tool user looks for in the archive (FMI 2.0 section 2.3: ``documentation/index.html``
is the entry point of the FMU's documentation): what the FMU is, its parameters with
type, variability, unit, start value, min/max and description (the items of an
Enumeration), its inputs and outputs, how it is wired in the study it belongs to, what
``sources/`` holds, and the paper the project implements. Nothing here is written per
FMU: every line comes from the spec, the variable table and the studies' connection
lists (``wiring.py``, the lists the SSP systems pack, read when the FMU is one of their
components; ``spec.extra["study"]`` overrides them).

``write(folder, spec, table, guid)`` writes the page into ``folder`` and gives the archive's members of the
documentation (``build_fmu`` zips them): ``documentation/index.html`` and ``model.png``
(FMI 2.0 section 2.3: the FMU's icon) when the spec has ``extra["icon"]`` (``icon_data``): a side
view of the arm at its start pose, with what the FMU is (plant, RNS-C, OS-C, reference).
With ``fmi_version=3`` the page is the FMI 2.0 FMU's with what differs in FMI 3.0 in front (its arrays, or that
it is the scalar variant), and the icon is ``terminalsAndIcons/icon.png`` (FMI 3.0 section 2.5.1).
"""
from __future__ import annotations

import html
import io
import re
from pathlib import Path

import casadi as ca
import numpy as np

from ..plant import ArmModel
from .codegen import Row, enumerations
from .mdesc import default_experiment, number_text
from .spec import FmuSpec
from .variables3 import SCALAR_SUFFIX, variables3
from .wiring import Connection, planar_connections, spatial_connections

# The archive member of the icon, by FMI version.
ICON_MEMBERS = {2: "model.png", 3: "terminalsAndIcons/icon.png"}

CITATION = ("D. N. Nenchev, R. Okawa, H. Sone, \u201cTask-space dynamics and motion/force control of "
            "fixed-base manipulators under reaction null-space-based redundancy resolution\u201d, "
            "Robotica, Cambridge University Press, 2015 (FirstView, published online 17 June 2015), "
            "pp. 1\u201318")
DOI = "10.1017/S0263574715000466"

# the component of a study an FMU is, from the end of its model identifier
_ROLES = (("_rns_controller", "controller"), ("_os_controller", "controller"), ("_controller", "controller"),
          ("_plant", "plant"), ("_trajectory", "trajectory"), ("_path", "path"))


def _e(x) -> str:
    return html.escape(str(x), quote=True)


def _num(x, typ: str) -> str:
    return "" if x is None else number_text(x, typ)


def _study_candidates(n: int, axes: tuple[str, ...]) -> list[tuple[str, str, list[Connection]]]:
    """(study, data flow in words, connections) of the project's studies for an arm of n joints.

    axes: the planar study's plane axes (from the FMU's base_force_* names)."""
    return [("the planar study (scenarios of rnsfmu/scenarios.toml)", "trajectory \u2192 controller \u2194 plant",
             planar_connections(n, axes)),
            ("the spatial study (rnsfmu/families/spatial/system.py)", "path \u2192 controller \u2194 plant",
             spatial_connections(n))]


def study_wiring(spec: FmuSpec) -> tuple[str, str, str, list[Connection]] | None:
    """(study, data flow, this FMU's component, the connections it takes part in), or None.

    The component comes from the end of the model identifier (_plant, _controller,
    _trajectory, _path); a study is chosen when every one of its connections at that
    component names a variable of this FMU with the right causality (outputs start,
    inputs end them), the one with most connections when several are (a spatial plant
    also has the planar study's connectors). The reference generators have no joints: their connections do
    not depend on the arm's size (n = 1 stands in)."""
    study = (spec.extra or {}).get("study")
    if study:
        return (study["name"], study.get("flow", ""), study["component"],
                [c for c in study["connections"] if study["component"] in (c[0], c[2])])
    mid = spec.model_identifier
    role = next((r for suffix, r in _ROLES if mid.endswith(suffix)), None)
    if role is None:
        return None
    ins, outs = {v.name for v in spec.inputs}, {v.name for v in spec.outputs}
    names = ins | outs
    n = len([x for x in names if re.fullmatch(r"tau\[\d+\]", x)]) or 1
    axes = tuple(sorted(x[len("base_force_"):] for x in names if re.fullmatch(r"base_force_[xyz]", x)))
    best = None
    for title, flow, conns in _study_candidates(n, axes if len(axes) == 2 else ("x", "z")):
        mine = [c for c in conns if role in (c[0], c[2])]
        if mine and all((c[1] in outs) if c[0] == role else (c[3] in ins) for c in mine):
            if best is None or len(mine) > len(best[3]):   # the study that uses most of it
                best = (title, flow, role, mine)
    return best


def _wiring_words(role: str, conns: list[Connection]) -> list[str]:
    """One sentence per peer and direction: 'From the plant: theta[1], ..., f_normal (as f_meas).'"""
    groups: dict[tuple[str, str], list[str]] = {}
    for a, ac, b, bc in conns:
        if b == role:
            groups.setdefault(("from", a), []).append(ac if ac == bc else f"{ac} (into {bc})")
        else:
            groups.setdefault(("to", b), []).append(ac if ac == bc else f"{ac} (as {bc})")
    lines = []
    for (direction, peer), items in groups.items():
        verb = "receives from the" if direction == "from" else "sends to the"
        lines.append(f"It {verb} <b>{_e(peer)}</b>: {', '.join(_e(i) for i in items)}.")
    return lines


def _variable_table(rows: list[Row], enums, with_start: bool) -> str:
    head = ["name", "type", "variability"] + (["start"] if with_start else []) + \
        ["unit", "min", "max", "description"]
    out = ["<table>", "<tr>" + "".join(f"<th>{h}</th>" for h in head) + "</tr>"]
    for r in rows:
        v = r.var
        typ, lo, hi, desc = v.type, v.min, v.max, _e(v.description)
        if v.name in enums:
            e = enums[v.name]
            typ, lo, hi = f"Enumeration ({e.type_name})", e.min, e.max
            desc += "<br>" + "; ".join(f"{value} = <code>{_e(name)}</code>" + (f": {_e(t)}" if t else "")
                                       for name, value, t in e.items)
        cells = [f"<code>{_e(v.name)}</code>", _e(typ), _e(r.variability)]
        if with_start:
            cells.append(_e(_num(v.start, v.type)))
        unit = v.unit if v.type == "Real" else ""
        cells += [_e(unit or ("1" if v.type == "Real" else "")),
                  _e(_num(lo, v.type) if v.type != "Boolean" else "0"),
                  _e(_num(hi, v.type) if v.type != "Boolean" else "1"), desc]
        out.append("<tr>" + "".join(f"<td>{c}</td>" for c in cells) + "</tr>")
    out.append("</table>")
    return "\n".join(out)


def _fmi3_note(spec: FmuSpec, table: list[Row], scalar: bool) -> str:
    """What differs in FMI 3.0, in front of the FMI 2.0 FMU's page: its arrays (variables3), or the scalar variant."""
    mid = spec.model_identifier
    e = _e
    arrays = [v for v in variables3(spec, table, scalar) if v.array]
    items = "".join(f"<li><code>{e(v.name)}</code> ({e(v.kind)}, {len(v.rows)} elements) = "
                    f"<code>{e(v.rows[0].var.name)}</code> .. <code>{e(v.rows[-1].var.name)}</code></li>"
                    for v in arrays)
    return ("<div style=\"border:1px solid #88a;padding:0 1em;background:#f4f6ff\">"
            "<h2>This is the FMI 3.0 version of the FMU</h2>"
            "<p>The same model (the same CasADi code) as the FMI 2.0 FMU the page below describes, with an FMI 3.0 "
            "co-simulation interface: value reference 0 is the independent variable <code>time</code>; Real variables "
            "are Float64, Integer ones Int32, the option parameters Enumerations (fmi3SetInt64); "
            "fmi3GetDirectionalDerivative and fmi3GetAdjointDerivative give the exact derivatives of the outputs. "
            + ("The variables are scalars with the FMI 2.0 names of the tables below (this is the scalar "
               "variant, <code>rnsfmu build --fmi 3 --scalar</code>; the array variant has the model identifier "
               "without <code>" + SCALAR_SUFFIX + "</code>).</p>" if scalar else
               "The tables below use the FMI 2.0 scalar names; in FMI 3.0 these are 1-D arrays:</p>"
               f"<ul>{items or '<li>none</li>'}</ul>")
            + "<p>Compile <code>sources/</code> with <code>-DFMI3_FUNCTION_PREFIX=" + e(mid) + "_</code> to link "
            "several FMUs into one program.</p></div>")


def index_html(spec: FmuSpec, table: list[Row], guid: str = "", fmi_version: int = 2, scalar: bool = False) -> str:
    """The text of documentation/index.html; ``fmi_version`` 3: with the FMI 3.0 note in front (``scalar``: of the
    scalar variant)."""
    if fmi_version == 3:
        page = index_html(spec, table, guid)
        return page.replace("<body>\n", "<body>\n" + _fmi3_note(spec, table, scalar) + "\n", 1)
    mid = spec.model_identifier
    enums = enumerations(spec)
    by_kind = {k: [r for r in table if r.kind == k] for k in ("parameter", "input", "output")}
    sub = ""
    if spec.substep_parameter:
        sub = (f" A communication step of length H is computed in ceil(H / <code>{_e(spec.substep_parameter)}"
               f"</code>) equal internal substeps.")
    body = [
        f"<h1>{_e(mid)}</h1>",
        f"<p>{_e(spec.description or mid)}</p>",
        "<p>FMI 2.0 co-simulation FMU generated by <b>rnsfmu</b> (CasADi code and one shared C wrapper). "
        f"{spec.n_states} internal state{'s' if spec.n_states != 1 else ''}.{sub} "
        "It can get, set and serialize its FMU state and provides directional derivatives of its "
        "outputs. A refused call returns fmi2Error and reports its reason through the logger, whatever "
        "loggingOn says; logCalls traces every call when enabled.</p>",
    ]
    if spec.model_exchange:
        exp = default_experiment(spec)
        text = "The same binary offers Model Exchange (the same outputs; no event indicators). "
        if spec.n_cstates:
            text += (f"Its {spec.n_cstates} continuous states are integrated by the importer's solver. The "
                     f"DefaultExperiment declares stepSize = {_e(exp['stepSize'])} s (stop time "
                     f"{_e(exp['stopTime'])} s): a fixed-step explicit solver (Euler) should take steps no longer "
                     "than that. With the default parameters explicit Euler stays finite at this step on the "
                     "project's planar, flexible-base and Panda plants; the stiff contact of the Panda plant "
                     "makes it go non-finite from about 3 ms (at 12 ms: after 0.34 s). A stiffer contact needs "
                     "a smaller step; a variable-step solver (CVode) chooses its own.")
        body.append(f"<p>{text}</p>")
    if guid:
        body.append(f"<p>GUID <code>{_e(guid)}</code></p>")
    wiring = study_wiring(spec)
    body.append("<h2>Where it belongs</h2>")
    if wiring:
        title, flow, role, conns = wiring
        body.append(f"<p>In {_e(title)}{' (' + _e(flow) + ')' if flow else ''} this FMU is the "
                    f"<b>{_e(role)}</b>. " + " ".join(_wiring_words(role, conns)) + "</p>")
        body.append("<p>Unconnected parameters and inputs keep their start values or the values of the "
                    "scenario's parameter set (SSP <code>.ssv</code>).</p>")
    else:
        body.append("<p>This FMU is not a component of one of the project's studies; connect its inputs "
                    "and outputs as the descriptions below say.</p>")
    for kind, title, with_start in (("parameter", "Parameters", True), ("input", "Inputs", True),
                                    ("output", "Outputs", False)):
        rows = by_kind[kind]
        body.append(f"<h2>{title} ({len(rows)})</h2>")
        body.append(_variable_table(rows, enums, with_start) if rows else "<p>none</p>")
    body += [
        "<h2>Sources</h2>",
        "<p><code>sources/</code> holds the complete C99 sources (<code>cosimulation.c</code>, the FMI core, "
        "<code>fmi2Functions.c</code>, its FMI 2.0 face, "
        f"<code>{_e(mid)}_model.c</code> and their headers, with the standard FMI 2.0 headers); "
        "<code>sources/buildDescription.xml</code> lists them. To link several FMUs into one program, "
        f"compile each with <code>-DFMI2_FUNCTION_PREFIX={_e(mid)}_</code>: the functions become "
        f"<code>{_e(mid)}_fmi2Instantiate</code>, ... and no other symbol clashes.</p>",
        "<h2>Reference</h2>",
        f"<p>{_e(CITATION)}, doi:<a href=\"https://doi.org/{DOI}\">{DOI}</a>.</p>",
    ]
    style = ("body{font-family:sans-serif;max-width:70em;margin:2em auto;line-height:1.4}"
             "table{border-collapse:collapse;font-size:90%}td,th{border:1px solid #bbb;padding:2px 6px;"
             "vertical-align:top;text-align:left}th{background:#eee}")
    return ("<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n"
            f"<title>{_e(mid)}</title>\n<style>{style}</style>\n</head>\n<body>\n"
            + "\n".join(body) + "\n</body>\n</html>\n")


def write(folder, spec: FmuSpec, table: list[Row], guid: str = "", fmi_version: int = 2,
          scalar: bool = False) -> list[tuple[str, Path | bytes]]:
    """Write ``folder/index.html``; the archive members of the documentation: (documentation/index.html, that
    file) and, when the spec has an icon, (ICON_MEMBERS[fmi_version], its PNG bytes)."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    page = folder / "index.html"
    page.write_text(index_html(spec, table, guid, fmi_version, scalar), encoding="utf-8")
    out: list[tuple[str, Path | bytes]] = [("documentation/index.html", page)]
    icon = (spec.extra or {}).get("icon")
    if icon:
        out.append((ICON_MEMBERS[fmi_version], icon_png(icon)))
    return out


# ------------------------------------------------------------------ model.png

ICON_TITLES = {"plant": "plant", "rns": "RNS-C", "os": "OS-C", "trajectory": "reference", "path": "reference"}


def icon_data(kind: str, desc=None) -> dict:
    """``spec.extra["icon"]``: the FMU's kind and, for an arm's FMUs, the arm's points at its start pose in a side
    view (planar arms: their plane; spatial arms: world x-z), base first, EE last (from the plant model)."""
    if kind not in ICON_TITLES:
        raise ValueError(f"unknown icon kind {kind!r}; expected one of {sorted(ICON_TITLES)}")
    data = {"kind": kind, "name": getattr(desc, "name", "")}
    if desc is not None:
        arm = ArmModel(desc)
        q = desc.q0 if desc.q0 is not None else np.zeros(desc.n)
        kin = arm.kinematics(ca.DM(q), arm.layout.values)
        pts = np.array(ca.horzcat(ca.DM.zeros(3), *kin.p, kin.p_ee))
        axes = list(desc.plane) if getattr(desc, "plane", None) is not None else [0, 2]
        data["points"] = [[round(float(v), 6) for v in pts[a]] for a in axes]
    return data


def icon_png(icon: dict, pixels: int = 128) -> bytes:
    """The icon as PNG bytes (deterministic: no metadata, fixed size): the arm's side view and a label."""
    import matplotlib            # (heavy to import: only when an icon is drawn)
    matplotlib.use("Agg")
    from matplotlib.figure import Figure
    fig = Figure(figsize=(1.0, 1.0), dpi=pixels)
    ax = fig.add_axes((0.0, 0.0, 1.0, 1.0))
    ax.set_axis_off()
    kind = icon["kind"]
    pts = icon.get("points")
    if pts:
        x, z = pts
        span = max(max(x) - min(x), max(z) - min(z), 1e-9)
        cx, cz = (max(x) + min(x)) / 2, (max(z) + min(z)) / 2
        ax.set_xlim(cx - 0.65 * span, cx + 0.65 * span), ax.set_ylim(cz - 0.75 * span, cz + 0.55 * span)
        colour = "#2d5b9a" if kind == "plant" else "#9aaccc"
        ax.plot(x, z, "-", color=colour, lw=4, solid_capstyle="round")
        ax.plot(x[1:-1], z[1:-1], "o", color="white", mec=colour, mew=1.5, ms=4)
        ax.plot([x[0]], [z[0]], "s", color="#444", ms=6)
        ax.plot([x[-1]], [z[-1]], "o", color="#c0392b", ms=4)
    else:                               # a reference generator: a rest-to-rest profile
        t = np.linspace(0.0, 1.0, 50)
        ax.set_xlim(-0.1, 1.1), ax.set_ylim(-0.35, 1.15)
        ax.plot(t, 10 * t ** 3 - 15 * t ** 4 + 6 * t ** 5, color="#2d5b9a", lw=3)
    if kind != "plant":
        ax.text(0.5, 0.06, ICON_TITLES[kind], transform=ax.transAxes, ha="center", va="bottom", fontsize=13,
                weight="bold", color="#1b2a41")
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=pixels, metadata={"Software": None})
    return buf.getvalue()


__all__ = ["index_html", "write", "study_wiring", "icon_data", "icon_png", "ICON_MEMBERS", "CITATION", "DOI"]
