"""The FMI 2 and FMI 3 C calls of the FMU blocks: one table per version naming the functions and their conventions.

The blocks (:mod:`cosim.runtime.blocks.fmi`, :mod:`cosim.runtime.blocks.model_exchange`) never
branch on the FMI version: they look a call up in the table of their FMU (:data:`FMI2` or
:data:`FMI3`) and build its arguments with the table's conventions. The names are the spec's, as
exported by the FMU's shared library and loaded by fmpy (``fmu._functions``).

>>> FMI3.types["Float64"].set, FMI2.types["Real"].get
('fmi3SetFloat64', 'fmi2GetReal')
>>> FMI2.values_args("c", "vr", 2, "buf"), FMI3.values_args("c", "vr", 2, "buf")
(('c', 'vr', 2, 'buf'), ('c', 'vr', 2, 'buf', 2))
"""

from __future__ import annotations

import ctypes
from dataclasses import dataclass, field
from types import MappingProxyType

__all__ = ["ValueType", "EventUpdate", "FmiCalls", "FMI2", "FMI3", "calls_for"]


@dataclass(frozen=True)
class EventUpdate:
    """What one ``fmi2NewDiscreteStates`` / ``fmi3UpdateDiscreteStates`` call reports."""

    again: bool
    terminate: bool
    nominals_changed: bool
    values_changed: bool
    next_time: float | None


@dataclass(frozen=True)
class ValueType:
    """How one FMI variable type crosses the C interface.

    Attributes
    ----------
    name : str
        The type as the model description spells it (``"Real"``, ``"Float32"``, ``"Int8"``, ...).
    set, get : str
        The setter and getter (``fmi2SetReal``, ``fmi3GetInt8``, ...).
    ctype : type
        The ctypes type of one value.
    kind : {"float", "int", "bool", "str", "bytes"}
        What a value is on the Python side.
    """

    name: str
    set: str
    get: str
    ctype: type
    kind: str


@dataclass(frozen=True)
class FmiCalls:
    """The calls of one FMI version, by concept.

    Attributes
    ----------
    version : int
        2 or 3.
    boolean : type
        ctypes type of the version's Boolean (``fmi2Boolean`` is an int, ``fmi3Boolean`` a bool).
    counted : bool
        The getters and setters take the number of values after the values (FMI 3).
    setup_experiment : bool
        Start time, stop time and tolerance go to ``fmi2SetupExperiment`` (FMI 2) rather than to
        ``fmi3EnterInitializationMode`` (FMI 3).
    types : mapping of str to ValueType
        Every variable type the version has, by name.
    get_state, set_state, free_state : str
        FMU state calls (rollback).
    derivatives, nominals, update_discrete : str
        Model-exchange calls that are named differently in the two versions.
    step_flags : int
        Boolean outputs of ``DoStep`` before ``lastSuccessfulTime`` (FMI 3: eventHandlingNeeded,
        terminateSimulation, earlyReturn; FMI 2: none, it reports through ``GetBooleanStatus``).
    """

    version: int
    boolean: type
    counted: bool
    setup_experiment: bool
    types: MappingProxyType
    get_state: str
    set_state: str
    free_state: str
    derivatives: str
    nominals: str
    update_discrete: str
    step_flags: int
    _update: object = field(repr=False)
    prefix: str = field(init=False)

    def __post_init__(self):
        object.__setattr__(self, "prefix", f"fmi{self.version}")

    def name(self, concept: str) -> str:
        """The spec's name of a call that only differs by its prefix, e.g. ``name("DoStep")``."""
        return self.prefix + concept

    def update_discrete_states(self, fn, check, c) -> EventUpdate:
        """One ``NewDiscreteStates`` (FMI 2, an event-info struct) or ``UpdateDiscreteStates`` (FMI 3, pointers)."""
        return self._update(fn, check, c)

    def values_args(self, c, vr, n_vr: int, values, n_values: int | None = None) -> tuple:
        """Arguments of a getter or setter of ``n_vr`` variables holding ``n_values`` values (FMI 3 arrays)."""
        if self.counted:
            return (c, vr, n_vr, values, n_vr if n_values is None else n_values)
        return (c, vr, n_vr, values)

    def enter_initialization(self, fn, check, c, t0: float, *, tolerance: float | None = None,
                             stop_time: float | None = None) -> None:
        """Pass the experiment and enter initialisation mode, each call's status through ``check(name, status)``."""
        tol = (tolerance is not None, 0.0 if tolerance is None else float(tolerance))
        stop = (stop_time is not None, 0.0 if stop_time is None else float(stop_time))
        if self.setup_experiment:
            check("fmi2SetupExperiment", fn["fmi2SetupExperiment"](c, int(tol[0]), tol[1], t0, int(stop[0]), stop[1]))
            check("fmi2EnterInitializationMode", fn["fmi2EnterInitializationMode"](c))
        else:
            check("fmi3EnterInitializationMode", fn["fmi3EnterInitializationMode"](c, tol[0], tol[1], t0,
                                                                                  stop[0], stop[1]))


def _update_fmi2(fn, check, c) -> EventUpdate:
    from fmpy.fmi2 import fmi2EventInfo

    info = fmi2EventInfo()
    check("fmi2NewDiscreteStates", fn["fmi2NewDiscreteStates"](c, ctypes.byref(info)))
    return EventUpdate(bool(info.newDiscreteStatesNeeded), bool(info.terminateSimulation),
                       bool(info.nominalsOfContinuousStatesChanged), bool(info.valuesOfContinuousStatesChanged),
                       float(info.nextEventTime) if info.nextEventTimeDefined else None)


def _update_fmi3(fn, check, c) -> EventUpdate:
    flags = [ctypes.c_bool() for _ in range(5)]
    nxt = ctypes.c_double()
    check("fmi3UpdateDiscreteStates", fn["fmi3UpdateDiscreteStates"](c, *[ctypes.byref(f) for f in flags],
                                                                     ctypes.byref(nxt)))
    again, terminate, nominals, values, defined = (bool(f.value) for f in flags)
    return EventUpdate(again, terminate, nominals, values, float(nxt.value) if defined else None)


def _types(version: int, rows) -> MappingProxyType:
    p = f"fmi{version}"
    return MappingProxyType({name: ValueType(name, f"{p}Set{c}", f"{p}Get{c}", ctype, kind)
                             for name, c, ctype, kind in rows})


#: FMI 2.0: four base types; an Enumeration travels as an Integer.
FMI2 = FmiCalls(
    version=2, boolean=ctypes.c_int, counted=False, setup_experiment=True,
    types=_types(2, [("Real", "Real", ctypes.c_double, "float"),
                     ("Integer", "Integer", ctypes.c_int, "int"),
                     ("Enumeration", "Integer", ctypes.c_int, "int"),
                     ("Boolean", "Boolean", ctypes.c_int, "bool"),
                     ("String", "String", ctypes.c_char_p, "str")]),
    get_state="fmi2GetFMUstate", set_state="fmi2SetFMUstate", free_state="fmi2FreeFMUstate",
    derivatives="fmi2GetDerivatives", nominals="fmi2GetNominalsOfContinuousStates",
    update_discrete="fmi2NewDiscreteStates", step_flags=0, _update=_update_fmi2,
)

#: FMI 3.0: sized numeric types; an Enumeration travels as an Int64; Binary has its own
#: calling convention (value sizes beside the values); Clock is not a value type here.
FMI3 = FmiCalls(
    version=3, boolean=ctypes.c_bool, counted=True, setup_experiment=False,
    types=_types(3, [("Float64", "Float64", ctypes.c_double, "float"),
                     ("Float32", "Float32", ctypes.c_float, "float"),
                     ("Int8", "Int8", ctypes.c_int8, "int"), ("UInt8", "UInt8", ctypes.c_uint8, "int"),
                     ("Int16", "Int16", ctypes.c_int16, "int"), ("UInt16", "UInt16", ctypes.c_uint16, "int"),
                     ("Int32", "Int32", ctypes.c_int32, "int"), ("UInt32", "UInt32", ctypes.c_uint32, "int"),
                     ("Int64", "Int64", ctypes.c_int64, "int"), ("UInt64", "UInt64", ctypes.c_uint64, "int"),
                     ("Enumeration", "Int64", ctypes.c_int64, "int"),
                     ("Boolean", "Boolean", ctypes.c_bool, "bool"),
                     ("String", "String", ctypes.c_char_p, "str"),
                     ("Binary", "Binary", ctypes.POINTER(ctypes.c_uint8), "bytes")]),
    get_state="fmi3GetFMUState", set_state="fmi3SetFMUState", free_state="fmi3FreeFMUState",
    derivatives="fmi3GetContinuousStateDerivatives", nominals="fmi3GetNominalsOfContinuousStates",
    update_discrete="fmi3UpdateDiscreteStates", step_flags=3, _update=_update_fmi3,
)


def calls_for(fmi_version: str) -> FmiCalls:
    """The table of a model description's ``fmiVersion`` (``"2.0"``, ``"3.0"``, ``"3.0-beta"``...)."""
    major = str(fmi_version).split(".")[0]
    if major == "2":
        return FMI2
    if major == "3":
        return FMI3
    raise ValueError(f"FMI version must be 2.x or 3.x, got {fmi_version!r}")
