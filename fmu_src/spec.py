"""What one FMU is, as data: its variables and the CasADi functions that compute them.

This is the contract between the model steps (``plant/``, ``controller/``) and the
generic FMU builder of this folder. A model contributes an :class:`FmuSpec`; the
builder generates C from its functions with ``casadi.CodeGenerator``, a variable
table for the one shared FMI 2.0 wrapper, a ``modelDescription.xml``, compiles and
zips. Nothing model-specific is written in C by hand.

Semantics of one co-simulation step from t to t + H (the wrapper implements them):

* ``init(p) -> x0``               the internal state after initialisation;
* ``step(x, u, p, t, h) -> x``    one substep of length h (u held); the wrapper takes
  ``ceil(H / h_max - 1e-9)`` equal substeps, h_max being the value of the parameter
  named ``substep_parameter`` (one substep of H when it is None);
* ``output(x, u, p, t) -> y``     the outputs at a communication point;
* ``output_fast(x, u, p, t) -> y[:m]`` (optional) the first m outputs alone, the same numbers as ``output``'s, for
  less work (a law's torque without its diagnostics): a read that asks for none of the other outputs gets them
  from it (the wrapper: ``rns_ensure_y``).

x, u, p and y are dense column vectors (``p`` in the order of ``parameters``, ``u`` of
``inputs``, ``y`` of ``outputs``). Integer and Boolean variables travel as doubles.

Model Exchange (``model_exchange=True``; the same binary then offers both interfaces, FMI 2.0
section 3). The state splits as x = [x_c; x_d]: the first ``n_cstates`` entries are the
continuous-time states, handed to the importer's solver, the rest are discrete states held
between events. Then

* ``derivatives(x, u, p, t) -> dx_c/dt``  (n_cstates entries; None when n_cstates = 0);
* ``event_update(x, u, p, t) -> x``      the state after an event (fmi2NewDiscreteStates): the
  wrapper takes its entries n_cstates.. as the new x_d (None: x_d never changes);
* ``state_variables``                     the names of the outputs that equal x_c, in order (each
  gets a local ``der(name)`` variable, the ModelStructure's Derivatives);
* the outputs are ``output(x, u, p, t)``, the same function as in co-simulation, and
  ``init(p)`` gives x_c and x_d at initialization.

The continuous states of co-simulation and of Model Exchange are the same numbers: in
co-simulation ``step`` integrates x_c over a substep with u held, and ``derivatives`` is the
right-hand side of that integration.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import casadi as ca


@dataclass(frozen=True)
class Variable:
    name: str
    start: float | None
    unit: str = ""
    description: str = ""
    type: str = "Real"            # Real | Integer | Boolean
    variability: str = "continuous"  # for parameters: fixed | tunable; inputs/outputs: continuous | discrete
    min: float | None = None
    max: float | None = None


@dataclass
class FmuSpec:
    model_identifier: str
    description: str
    parameters: list[Variable]
    inputs: list[Variable]
    outputs: list[Variable]
    n_states: int
    init: ca.Function
    step: ca.Function
    output: ca.Function
    substep_parameter: str | None = None
    extra: dict = field(default_factory=dict)
    # Model Exchange (see the module docstring); model_exchange=False: co-simulation only
    model_exchange: bool = False
    derivatives: ca.Function | None = None
    event_update: ca.Function | None = None
    state_variables: tuple[str, ...] = ()
    output_fast: ca.Function | None = None      # the first outputs alone, cheaper (the module docstring)

    @property
    def n_fast_outputs(self) -> int:
        """How many leading outputs ``output_fast`` gives (all of them without it)."""
        return int(self.output_fast.nnz_out(0)) if self.output_fast is not None else len(self.outputs)

    @property
    def n_cstates(self) -> int:
        """Number of continuous-time states (Model Exchange); 0 without derivatives."""
        return int(self.derivatives.numel_out(0)) if self.derivatives is not None else 0
