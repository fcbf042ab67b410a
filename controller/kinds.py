"""The control laws' kinds and the option values the laws share, defined once.

* ``KINDS``: the laws, ``"rns"`` (RNS-C, (32)-(33)) and ``"os"`` (OS-C, (5)-(6)), in the order the FMUs, the
  scenarios and the CLI list them; every law module (planar ``laws.py``, ``flex.py``, spatial ``spatial.py``) and
  every importer (scenarios, CLI) takes them from here;
* ``FB_MODES``: the values of RNS-C's option ``fb_mode``, how the law obtains the base force F_B (planar and
  spatial alike): 0 consistent (the Lagrange multiplier under the very torque computed), 1 delayed (the measured
  base force or wrench), 2 zero;
* ``check_kind``: the one check of a kind, with the one message.
"""
from __future__ import annotations

from ..plant.description import DescriptionError

KINDS = ("rns", "os")
FB_MODES = {"consistent": 0, "delayed": 1, "zero": 2}


def check_kind(kind: str) -> str:
    """``kind`` if it is one of ``KINDS``, else a DescriptionError naming them."""
    if kind not in KINDS:
        raise DescriptionError(f"unknown controller kind {kind!r}; expected one of {KINDS}")
    return kind
