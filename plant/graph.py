"""A rewrite of CasADi SX graphs that keeps every operation's result: the operations that depend only on some
inputs, taken out into a function of their own (``split_invariant``).

A model's dynamics takes its parameters as an input (an FMU parameter can be changed before a run), so the
generated C recomputes, at every call, what depends on the parameters alone: a link's spatial inertia from its
mass, centre of mass and inertia entries, the payload merged into the last link, the contact normal made unit.
Called four times per RK4 substep (and 40 times per 1 ms step of the plant) those are the same numbers every
time. ``split_invariant(f, ["q"])`` gives ``pre(q) -> d`` and ``main(*inputs, d)``: ``main`` performs the
operations of ``f`` that depend on the other inputs, reading what depends on ``q`` alone from ``d``, which
``pre`` computes with the operations of ``f``. Every operation is the one ``f`` performed on the same operands,
so ``main(*a, pre(q))`` equals ``f(*a)`` to the last bit (tests/test_graph.py).

It works on the instruction list of an SX Function (``Function.instruction_id`` and friends), interpreting each
instruction again with ``SX.binary``/``SX.unary``; an SX graph that calls other Functions is refused.
"""
from __future__ import annotations

from typing import Sequence

import casadi as ca

def split_invariant(f: ca.Function, fixed: Sequence[str], name: str | None = None,
                    opts: dict | None = None) -> tuple[ca.Function, ca.Function]:
    """(pre, main) of the SX Function ``f``: ``pre(*fixed inputs) -> d`` computes every operation of ``f`` whose
    operands depend only on the inputs named ``fixed`` and whose result an operation depending on the other
    inputs (or an output) uses; ``main(*inputs of f, d)`` computes the rest, with f's input and output names
    (``d`` last). ``main(*a, pre(*a_fixed)) == f(*a)`` bit for bit."""
    if not f.is_a("SXFunction"):
        raise TypeError(f"split_invariant: {f.name()} is not an SX Function")
    name = name or f.name()
    opts = {"cse": True} if opts is None else opts
    fixed_idx = [f.index_in(n) for n in fixed]
    sx_in = f.sx_in()
    expr: list = [None] * f.sz_w()           # an invariant slot's value as an expression of the fixed inputs
    invariant: list = [False] * f.sz_w()     # whether it depends on the fixed inputs alone
    computed: list = [False] * f.sz_w()      # invariant and the result of an operation (not an input, a constant)
    lifted: list = [None] * f.sz_w()         # its symbol in main, once main uses it
    main_expr: list = [None] * f.sz_w()      # each slot's value in main
    pre_out, d_syms = [], []
    outs = [[None] * f.nnz_out(i) for i in range(f.n_out())]

    def in_main(slot):
        """The slot's value as main sees it: an invariant computed value becomes an entry of d."""
        if computed[slot]:
            if lifted[slot] is None:
                lifted[slot] = ca.SX.sym(f"d_{len(d_syms)}")
                d_syms.append(lifted[slot])
                pre_out.append(expr[slot])
            return lifted[slot]
        return main_expr[slot]

    for k in range(f.n_instructions()):
        op, i, o = f.instruction_id(k), f.instruction_input(k), f.instruction_output(k)
        if op == ca.OP_OUTPUT:
            outs[o[0]][o[1]] = in_main(i[0])
            continue
        if op == ca.OP_INPUT:
            value = sx_in[i[0]].nz[i[1]]
            inv, comp, mval = i[0] in fixed_idx, False, value
        elif op == ca.OP_CONST:
            value = ca.SX(f.instruction_constant(k))
            inv, comp, mval = True, False, value
        elif len(i) not in (1, 2) or op == ca.OP_CALL:
            raise TypeError(f"split_invariant: {f.name()} has an instruction ({op}) this rewrite does not know")
        else:
            inv = all(invariant[j] for j in i)
            comp = inv
            value = mval = None                  # expr: needed only where every operand is invariant (pre's work)
            if inv:
                args = [expr[j] for j in i]
                value = ca.SX.binary(op, *args) if len(i) == 2 else ca.SX.unary(op, args[0])
            else:
                margs = [in_main(j) for j in i]
                mval = ca.SX.binary(op, *margs) if len(i) == 2 else ca.SX.unary(op, margs[0])
        slot = o[0]
        expr[slot], invariant[slot], computed[slot], lifted[slot], main_expr[slot] = value, inv, comp, None, mval

    d = ca.vertcat(*d_syms) if d_syms else ca.SX(0, 1)
    fixed_syms = [sx_in[j] for j in fixed_idx]
    pre = ca.Function(f"{name}_pre", fixed_syms, [ca.vertcat(*pre_out) if pre_out else ca.SX(0, 1)],
                      [f.name_in(j) for j in fixed_idx], ["d"], opts)
    out_expr = []
    for i, nzs in enumerate(outs):
        sp = f.sparsity_out(i)
        out_expr.append(ca.SX(sp, ca.vertcat(*nzs)) if nzs else ca.SX(sp))
    main = ca.Function(f"{name}_main", [*sx_in, d], out_expr, [*f.name_in(), "d"], f.name_out(), opts)
    return pre, main
