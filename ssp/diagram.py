"""The block diagram of an SSP system, drawn from its .ssd: Mermaid text (for Markdown) and a PNG (matplotlib).

Generic (no scenario, no study): the components are the .ssd's elements, the arrows its connections, grouped by
(source component, target component) and labelled with the connector names; ``name[1]``, ``name[2]`` ...
``name[n]`` collapse to ``name[1..n]``. A component some of whose outputs depend directly on its inputs (its
FMU's ModelStructure) is marked "direct feedthrough"; the title gives the system's step size.

    info = runner.load(path, tmpdir)        # the checked archive
    text = mermaid(info)                    # ```mermaid ...``` in docs/using-the-fmus.md
    plot(info, "system.png")
"""
from __future__ import annotations

import re
from collections import OrderedDict
from pathlib import Path

from .runner import SystemInfo, feedthrough

_INDEXED = re.compile(r"^(.*)\[(\d+)\]$")


def collapse(names: list[str]) -> list[str]:
    """['theta[1]', 'theta[2]', 'theta[3]', 'f'] -> ['theta[1..3]', 'f'] (runs of consecutive indices only)."""
    out: list[str] = []
    run_base, run_lo, run_hi = None, 0, 0

    def flush():
        if run_base is not None:
            out.append(f"{run_base}[{run_lo}]" if run_lo == run_hi else f"{run_base}[{run_lo}..{run_hi}]")

    for name in names:
        m = _INDEXED.match(name)
        if m and m.group(1) == run_base and int(m.group(2)) == run_hi + 1:
            run_hi += 1
            continue
        flush()
        if m:
            run_base, run_lo, run_hi = m.group(1), int(m.group(2)), int(m.group(2))
        else:
            run_base = None
            out.append(name)
    flush()
    return _collapse_axes(out)


def _collapse_axes(names: list[str]) -> list[str]:
    """['v_x', 'v_y', 'v_z'] -> ['v_{x,y,z}'] (consecutive names that differ only in a final _x/_y/_z)."""
    out: list[str] = []
    for name in names:
        base, _, axis = name.rpartition("_")
        prev = out[-1] if out else ""
        if base and axis in ("x", "y", "z") and prev.startswith(base + "_") and (
                prev[len(base) + 1:] in ("x", "y") or prev[len(base) + 1:].startswith("{")):
            tail = prev[len(base) + 1:].strip("{}")
            out[-1] = f"{base}_{{{tail},{axis}}}"
            continue
        out.append(name)
    return out


def edges(info: SystemInfo) -> "OrderedDict[tuple[str, str], list[str]]":
    """(source, target) -> labels 'out' or 'out -> in' (collapsed), in the order of the .ssd's connections."""
    grouped: OrderedDict[tuple[str, str], list[tuple[str, str]]] = OrderedDict()
    for a, ca, b, cb in info.connections:
        grouped.setdefault((a, b), []).append((ca, cb))
    out: OrderedDict[tuple[str, str], list[str]] = OrderedDict()
    for key, pairs in grouped.items():
        starts, ends = collapse([p[0] for p in pairs]), collapse([p[1] for p in pairs])
        if len(starts) != len(ends):          # runs that do not line up: every connection on its own
            starts, ends = [p[0] for p in pairs], [p[1] for p in pairs]
        out[key] = [x if x == y else f"{x} -> {y}" for x, y in zip(starts, ends)]
    return out


_MERMAID_ENTITIES = {'"': "#quot;", "<": "#lt;", "#": "#35;", "`": "#96;", "&": "#amp;"}   # '>' is harmless
                                                                              # in a quoted label ('a -> b')


def text(value) -> str:
    """Text from the archive (a system, FMU or connector name) as Mermaid label text: on one line (control
    characters become spaces) and with the characters that end a label or start markup as Mermaid entity codes,
    so no name can close its label or add a statement to the chart."""
    out = []
    for ch in str(value):
        if ord(ch) < 32 or ord(ch) == 127 or ch in "\u2028\u2029\x85":
            out.append(" ")
        else:
            out.append(_MERMAID_ENTITIES.get(ch, ch))
    return "".join(out)


def _caption(comp) -> str:
    md = comp.model_description
    ident = md.coSimulation.modelIdentifier if md.coSimulation is not None else md.modelName
    return f"{text(comp.name)}<br/>{text(ident)}" + ("<br/><i>direct feedthrough</i>" if feedthrough(md) else "")


def mermaid(info: SystemInfo) -> str:
    """The diagram as a Mermaid flowchart (left to right), one node per component, one arrow per component pair.
    Node ids are the component names (``archive.check_component_name``: letters, digits, '_', '-'); every other
    text from the archive goes through :func:`text`."""
    step = f", step {info.step_size * 1e3:g} ms" if info.step_size else ""
    lines = ["```mermaid", "flowchart LR",
             f"  %% {text(info.name)}: generated from the .ssd by rnsfmu diagram{step}"]
    for comp in info.components:
        lines.append(f'  {comp.name}["{_caption(comp)}"]')
    for (a, b), labels in edges(info).items():
        lines.append(f'  {a} -- "{text(", ".join(labels))}" --> {b}')
    lines.append("```")
    return "\n".join(lines)


def plot(info: SystemInfo, path, title: str | None = None) -> Path:
    """The diagram as a PNG: components as boxes in data-flow order, arrows above (forward) and below (feedback)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import FancyArrowPatch, FancyBboxPatch
    order = list(info.order)
    pos = {name: (3.2 * i, 0.0) for i, name in enumerate(order)}
    comps = {c.name: c for c in info.components}
    fig, ax = plt.subplots(figsize=(max(6.0, 3.6 * len(order)), 3.4))
    for name, (x, y) in pos.items():
        c = comps[name]
        md = c.model_description
        ident = md.coSimulation.modelIdentifier if md.coSimulation is not None else md.modelName
        ax.add_patch(FancyBboxPatch((x - 1.0, y - 0.45), 2.0, 0.9, boxstyle="round,pad=0.05", fc="#eef3fb",
                                    ec="#2d5b9a", lw=1.4))
        text = f"{name}\n{ident}" + ("\n(direct feedthrough)" if feedthrough(md) else "")
        ax.text(x, y, text, ha="center", va="center", fontsize=8)
    for (a, b), labels in edges(info).items():
        (xa, _), (xb, _) = pos[a], pos[b]
        forward = xb > xa
        lvl = 0.45 if forward else -0.45       # forward arrows above the boxes, feedback below (arc3 bends them)
        arrow = FancyArrowPatch((xa + (0.3 if forward else -0.3), lvl), (xb - (0.3 if forward else -0.3), lvl),
                                connectionstyle="arc3,rad=-0.35", arrowstyle="-|>", mutation_scale=12,
                                lw=1.1, color="#444")
        ax.add_patch(arrow)
        xm = (xa + xb) / 2
        ym = lvl + (0.35 + 0.11 * abs(xb - xa)) * (1 if forward else -1)
        label = "\n".join(_wrap(", ".join(labels), 38))
        ax.text(xm, ym, label, ha="center", va="bottom" if forward else "top", fontsize=6.5, color="#333")
    xs = [p[0] for p in pos.values()]
    ax.set_xlim(min(xs) - 1.6, max(xs) + 1.6), ax.set_ylim(-1.9, 1.7)
    ax.axis("off")
    step = f" (step {info.step_size * 1e3:g} ms)" if info.step_size else ""
    ax.set_title(title or f"{info.name}{step}", fontsize=10)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def _wrap(text: str, width: int) -> list[str]:
    import textwrap
    return textwrap.wrap(text, width, break_on_hyphens=False) or [""]
