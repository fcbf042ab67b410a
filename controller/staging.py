"""A law as an MX graph of compact SX pieces whose branches are conditional calls (issue 21 item 1).

An SX expression computes both sides of every ``ca.if_else`` (the unselected one is discarded), so a law's
options and its damped inverses cost their full price even when they are off. Here the pieces of a law are
SX Functions of the values they are given, joined by an MX graph; at a branch, ``select`` calls only the side
the condition picks (``casadi.Function.conditional``: an ``if`` in the generated C). Each piece performs the
operations the one-graph law performed, on the same values, so the results are the same IEEE numbers (up to the
sign of a zero: ``if_else`` added the unselected side's 0).

The values passed between pieces keep their sparsity (a structural zero stays one); a branch's outputs are
dense (the two sides of a switch must agree).
"""
from __future__ import annotations

from typing import Callable

import casadi as ca


def _symbols(sym, args: dict) -> dict:
    return {k: sym.sym(k, ca.Sparsity(v.sparsity())) for k, v in args.items()}


def lift(name: str, fn: Callable, args: dict, sx: bool = True) -> ca.Function:
    """The Function ``name`` of ``fn(**args)`` on symbols of the values ``args`` ({name: MX or SX value}): SX
    (``sx``, a compact straight-line piece, common subexpressions merged) or MX (a piece that calls others).
    ``fn`` returns a tuple of expressions."""
    syms = _symbols(ca.SX if sx else ca.MX, args)
    outs = [ca.densify(o) for o in fn(**syms)]
    opts = {"cse": True} if sx else {}
    return ca.Function(name, list(syms.values()), outs, list(syms), [f"o{i}" for i in range(len(outs))], opts)


def stage(name: str, fn: Callable, **args) -> tuple:
    """``fn(**args)`` as a call of its SX piece (``lift``)."""
    return tuple(lift(name, fn, args).call(list(args.values())))


def select(name: str, cond, when_true: Callable, when_false: Callable, sx: bool = True, **args) -> tuple:
    """``when_true(**args)`` if ``cond`` (an MX scalar, 0 or 1) else ``when_false(**args)``: only that side runs.
    Both sides take all of ``args`` (each uses what it needs) and return tuples of the same shapes; ``sx``: the
    sides are straight-line SX pieces (False: MX pieces calling further stages and selects)."""
    on, off = lift(f"{name}_on", when_true, args, sx), lift(f"{name}_off", when_false, args, sx)
    for i in range(on.n_out()):
        if on.size_out(i) != off.size_out(i):
            raise ValueError(f"{name}: output {i} is {on.size_out(i)} on one side and {off.size_out(i)} on the other")
    return tuple(ca.Function.conditional(name, [off], on).call([cond, *args.values()]))
