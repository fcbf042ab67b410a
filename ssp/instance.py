"""One FMI 2.0 co-simulation instance on fmpy's ``FMU2Slave``: the one wrapper the runner (``runner.simulate``,
one per component of a system) and the linear analysis (``rnsfmu.analysis_fmu``, a single FMU file) use.

``FmuInstance(md, unzipdir, name)`` loads the FMU's binary from an extracted FMU (``md``: its
``fmpy`` model description), with the variables by name (``vars``, ``vr``); ``FmuInstance.open(fmu_file, name)``
extracts a single ``.fmu`` into a temporary folder of its own (removed by ``close``) and instantiates it.
``set`` writes values by name with the variable's type (``sspxml.value_type``: Real, Integer, Boolean),
``get`` reads Reals, ``start`` (re)starts an instance (fmi2Reset unless fresh, parameters, Initialization
Mode), ``derivative`` is one ``fmi2GetDirectionalDerivative``. ``error`` is the exception type its refusals raise
(a subclass may name its own).

The hot path (``raw()``, after instantiation): :class:`RawCalls`, the FMU's own ``fmi2GetReal``, ``fmi2SetReal`` and
``fmi2DoStep`` called through ctypes prototypes over plain addresses (the instance, the value-reference and value
arrays as integers), with none of fmpy's per-call work (its argument conversion, array building, status check and
call logging); the caller reads the status. ``value_refs(names)`` builds the value-reference array once.
The runner's stepping loop and ``rnsfmu bench``'s "FMU ctypes" row both call these."""
from __future__ import annotations

import ctypes
import shutil
import tempfile

import numpy as np

from .sspxml import SSPError, value_type

# fmi2GetReal / fmi2SetReal (component, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[]) and fmi2DoStep
# (component, currentCommunicationPoint, communicationStepSize, noSetFMUStatePriorToCurrentPoint) with every pointer
# as void*: called with integers, ctypes converts nothing but them
_VALUES = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_size_t, ctypes.c_void_p)
_DO_STEP = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_void_p, ctypes.c_double, ctypes.c_double, ctypes.c_int)


class RawCalls:
    """One instantiated FMU's ``get_real(c, vr, n, values)``, ``set_real(c, vr, n, values)`` and
    ``do_step(c, t, h, no_set_prior)``, each returning the fmi2Status as an int; ``c`` is the instance's address,
    ``vr`` and ``values`` the addresses of a ``c_uint`` and a ``double`` array of ``n`` elements (``address(a)``
    of a ctypes array or a numpy array). Nothing is checked: the caller keeps the arrays, the instance and its
    library alive while it calls."""

    def __init__(self, fmu):
        if not fmu.component:
            raise SSPError(f"{fmu.instanceName}: the raw calls need an instantiated FMU")
        self.c = int(fmu.component)
        self.get_real = _VALUES(_address(fmu.dll.fmi2GetReal))
        self.set_real = _VALUES(_address(fmu.dll.fmi2SetReal))
        self.do_step = _DO_STEP(_address(fmu.dll.fmi2DoStep))


def _address(function) -> int:
    return ctypes.cast(function, ctypes.c_void_p).value


def address(array) -> int:
    """The address of the first element of a ctypes array or a (C-contiguous) numpy array."""
    if isinstance(array, ctypes.Array):
        return ctypes.addressof(array)
    if not array.flags.c_contiguous:
        raise ValueError("a raw call needs a C-contiguous array")
    return array.ctypes.data


class FmuInstance:
    """One FMU instance: ``fmu`` (the FMU2Slave), ``md`` (its model description), ``vars`` / ``vr`` by name."""

    error = SSPError

    def __init__(self, md, unzipdir, name: str):
        from fmpy.fmi2 import FMU2Slave            # fmpy loads the FMU's shared library: only when one runs
        self.md, self.name = md, name
        self.vars = {v.name: v for v in md.modelVariables}
        self.vr = {n: v.valueReference for n, v in self.vars.items()}
        self.fmu = FMU2Slave(guid=md.guid, unzipDirectory=str(unzipdir), modelIdentifier=md.coSimulation.modelIdentifier,
                             instanceName=name)
        self.instantiated, self.fresh, self._tmp = False, True, None

    @classmethod
    def open(cls, path, name: str = "instance", **instantiate):
        """The FMU file ``path`` extracted into a temporary folder of its own and instantiated
        (``instantiate``: fmpy's ``instantiate`` options)."""
        from fmpy import extract, read_model_description
        md = read_model_description(str(path))
        tmp = tempfile.mkdtemp(prefix="rnsfmu_instance_")
        try:
            self = cls(md, extract(str(path), tmp), name)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        self._tmp = tmp
        self.fmu.instantiate(**instantiate)
        self.instantiated = True
        return self

    def set(self, values: dict) -> None:
        """Set variables by name, each with its type (Real, Integer rounded, Boolean as value > 0.5)."""
        by = {"Real": [], "Integer": [], "Boolean": []}
        for n, v in values.items():
            if n not in self.vars:
                raise self.error(f"FMU {self.md.modelName!r} has no variable {n!r}")
            by[value_type(self.vars[n])].append((self.vr[n], v))
        if by["Real"]:
            self.fmu.setReal([a for a, _ in by["Real"]], [float(b) for _, b in by["Real"]])
        if by["Integer"]:
            self.fmu.setInteger([a for a, _ in by["Integer"]], [int(round(b)) for _, b in by["Integer"]])
        if by["Boolean"]:
            self.fmu.setBoolean([a for a, _ in by["Boolean"]], [bool(b > 0.5) for _, b in by["Boolean"]])

    def value_refs(self, names) -> ctypes.Array:
        """The value references of ``names`` as a ``c_uint`` array (for :class:`RawCalls`)."""
        names = list(names)
        return (ctypes.c_uint * len(names))(*[self.vr[n] for n in names])

    def raw(self) -> RawCalls:
        """The instance's fmi2GetReal / fmi2SetReal / fmi2DoStep without fmpy's layer (:class:`RawCalls`)."""
        return RawCalls(self.fmu)

    def get(self, names) -> np.ndarray:
        """The Real variables ``names``."""
        return np.array(self.fmu.getReal([self.vr[n] for n in names]))

    def start(self, params: dict, leave_init: bool = True) -> None:
        """(Re)start: fmi2Reset (unless fresh), parameters, Initialization Mode (exited if ``leave_init``)."""
        if not self.fresh:
            self.fmu.reset()
        self.fresh = False
        self.fmu.setupExperiment(startTime=0.0)
        self.set(params)
        self.fmu.enterInitializationMode()
        if leave_init:
            self.fmu.exitInitializationMode()

    def derivative(self, unknowns, known) -> np.ndarray:
        """d(unknowns) / d(known): one fmi2GetDirectionalDerivative call with seed 1."""
        return np.array(self.fmu.getDirectionalDerivative([self.vr[n] for n in unknowns], [self.vr[known]], [1.0]))

    def close(self) -> None:
        """fmi2Terminate, fmi2FreeInstance, and the temporary folder of ``open`` removed."""
        try:
            self.fmu.terminate()
        finally:
            self.fmu.freeInstance()
            if self._tmp is not None:
                shutil.rmtree(self._tmp, ignore_errors=True)
