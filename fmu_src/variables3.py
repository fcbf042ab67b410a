"""The FMI 3.0 variables of an FMU: its variable table (codegen.rows, the FMI 2.0 scalar variables) seen as FMI 3.0
array and scalar variables, with ``time`` and the ``der()`` variables of Model Exchange.

The FMI 3.0 FMU is built from the same :class:`FmuSpec`, the same generated CasADi C and the same variable table
(``model_config.h``) as the FMI 2.0 one; ``model_config3.h`` (codegen.config_header3), the FMI 3.0
``modelDescription.xml`` (mdesc.model_description with ``fmi_version=3``) and the FMI 3.0 face of the
documentation (docs.index_html) are written from the variables of this module:

* **array variables** (FMI 3.0 section 2.4.7.4 ``<Dimension>``): a run of consecutive rows
  of the table named ``base[1]`` .. ``base[n]`` of the same kind, type, unit, variability
  and range becomes one 1-D array variable ``base`` with ``<Dimension start="n"/>``, its
  elements in order (``theta`` = theta[1..n], ``tau``, ``theta0`` ...); every other row
  is a scalar variable of the same name as in FMI 2.0.
  With ``scalar`` (``rnsfmu build --fmi 3 --scalar``, for importers that take no arrays) no row is
  grouped: every variable is a scalar named as in FMI 2.0 (``theta[1]`` ..., a structured name), and the
  FMU's model identifier is ``<id>_scalar`` (:data:`SCALAR_SUFFIX`, :func:`scalar_spec`: binary, archive,
  folder, C symbols and instantiation token all differ), so both variants live side by side;
* **value references**: 0 is ``time`` (``causality="independent"``, which FMI 3.0 requires),
  then 1, 2, ... the variables in the order of the table (parameters, inputs, outputs);
* **types**: Real -> ``Float64``, Integer -> ``Int32``, Boolean -> ``Boolean``, an
  Enumeration option (codegen.enumerations) -> ``Enumeration`` of an ``<EnumerationType>``
  (set and got with fmi3SetInt64/fmi3GetInt64, section 2.2.6.4);
* **Model Exchange** (``spec.model_exchange``, FMI 3.0 section 3): the continuous states x_c are the output
  variables of ``spec.state_variables`` grouped as above (the plant: the arrays ``theta``, ``theta_dot``), each
  with a local ``der(<name>)`` of the same shape (``derivative`` = its VR; VRs after the other variables).
"""
from __future__ import annotations

import dataclasses
import re
from dataclasses import dataclass

from . import codegen
from .codegen import TIME_VR, Row, SpecError, enumerations
from .spec import FmuSpec

TYPES = {"Real": "Float64", "Integer": "Int32", "Boolean": "Boolean"}
SCALAR_SUFFIX = "_scalar"

_ELEMENT = re.compile(r"^(.+)\[(\d+)\]$")


@dataclass
class Var3:
    """One FMI 3.0 variable: a scalar row of the table, or a 1-D array of consecutive rows."""
    vr: int
    name: str
    rows: list[Row]
    type: str                 # Float64 | Int32 | Boolean | Enumeration
    array: bool
    xc: int = -1              # a continuous state: its first index in x_c; a der() variable: in dx_c/dt
    der_of: "Var3 | None" = None   # a der() variable: the state variable it is the derivative of

    @property
    def kind(self) -> str:
        return "local" if self.der_of is not None else self.rows[0].kind

    @property
    def count(self) -> int:
        return len(self.rows)

    @property
    def var(self):
        return self.rows[0].var

    @property
    def description(self) -> str:
        if self.der_of is not None:
            return f"time derivative of {self.der_of.name}"
        if not self.array:
            return self.var.description
        texts = [re.sub(rf",? (joint|element) {k}$", "", r.var.description)
                 for k, r in enumerate(self.rows, start=1)]
        if len(set(texts)) == 1:
            return f"{texts[0]} (array of {len(self.rows)}, element k: joint k)"
        return "; ".join(f"[{k}] {r.var.description}" for k, r in enumerate(self.rows, start=1))


def _same_array(a: Row, b: Row) -> bool:
    return (a.kind == b.kind and a.var.type == b.var.type and a.var.unit == b.var.unit
            and a.variability == b.variability and a.var.min == b.var.min and a.var.max == b.var.max)


def variables3(spec: FmuSpec, table: list[Row], scalar: bool = False) -> list[Var3]:
    """The FMI 3.0 variables of the table (time not included; its VR is TIME_VR). ``scalar``: no arrays, every
    row its own scalar variable under its FMI 2.0 name (``theta[1]`` ...; ``rnsfmu build --fmi 3 --scalar``)."""
    enums = enumerations(spec)
    for r in table:
        if r.kind not in codegen.KINDS:
            raise SpecError(f"{r.var.name}: kind {r.kind!r} has no FMI 3.0 mapping here")
    out: list[Var3] = []
    i = 0
    while i < len(table):
        r = table[i]
        m = _ELEMENT.match(r.var.name)
        group = [r]
        if m and m.group(2) == "1" and r.var.name not in enums and not scalar:
            base = m.group(1)
            j = i + 1
            while j < len(table):
                mj = _ELEMENT.match(table[j].var.name)
                if not (mj and mj.group(1) == base and int(mj.group(2)) == len(group) + 1
                        and _same_array(r, table[j]) and table[j].var.name not in enums):
                    break
                group.append(table[j])
                j += 1
        if len(group) > 1:
            name, typ = m.group(1), TYPES[r.var.type]
        else:
            name = r.var.name
            typ = "Enumeration" if name in enums else TYPES[r.var.type]
        out.append(Var3(len(out) + 1, name, group, typ, len(group) > 1))
        i += len(group)
    names = [v.name for v in out] + ["time"]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise SpecError(f"FMI 3.0 variable names clash (an array base name is also a variable): {dup}")
    return out


def vr_of_rows(vars3: list[Var3]) -> dict[int, int]:
    """FMI 2.0 row VR -> FMI 3.0 VR of the variable holding it."""
    return {r.vr: v.vr for v in vars3 for r in v.rows}


def states3(spec: FmuSpec, table: list[Row], vars3: list[Var3]) -> list[Var3]:
    """Model Exchange: mark the state variables (xc) and return their der() variables (VRs after vars3).

    Every FMI 3.0 variable holding a state must be a run of whole consecutive entries of x_c."""
    if not spec.model_exchange or not spec.state_variables:
        return []
    pos = {name: i for i, name in enumerate(spec.state_variables)}
    ders = []
    for v in vars3:
        idx = [pos.get(r.var.name) for r in v.rows]
        if all(i is None for i in idx):
            continue
        if any(i is None for i in idx) or idx != list(range(idx[0], idx[0] + len(idx))):
            raise SpecError(f"FMI 3.0 variable {v.name}: its elements are not consecutive continuous states "
                            f"(state_variables {list(spec.state_variables)})")
        v.xc = idx[0]
    nxt = len(vars3) + 1
    for v in sorted((v for v in vars3 if v.xc >= 0), key=lambda v: v.xc):
        unit = codegen.DERIVATIVE_UNITS.get(v.var.unit, f"{v.var.unit}/s")
        rows = [Row(-1, "local", v.xc + k, codegen.Variable(f"der({r.var.name})", None, unit, ""), "continuous")
                for k, r in enumerate(v.rows)]
        ders.append(Var3(nxt, f"der({v.name})", rows, "Float64", v.array, v.xc, v))
        nxt += 1
    if sum(d.count for d in ders) != spec.n_cstates:
        raise SpecError(f"{spec.n_cstates} continuous states, but the state variables hold "
                        f"{sum(d.count for d in ders)} elements")
    return ders


def scalar_spec(spec: FmuSpec) -> FmuSpec:
    """The spec of the scalar variant: the same, under the model identifier ``<id>_scalar``."""
    return dataclasses.replace(spec, model_identifier=spec.model_identifier + SCALAR_SUFFIX)


__all__ = ["Var3", "variables3", "vr_of_rows", "states3", "scalar_spec", "SCALAR_SUFFIX", "TIME_VR", "TYPES"]
