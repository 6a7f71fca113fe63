"""The block interface of a co-simulation: ports, statuses, errors and the :class:`Block` base class.

Every block has named input and output *ports* (name, size, unit, FMI type), declares which
outputs depend directly on which inputs (direct feedthrough), and exposes its values as two flat
``float64`` arrays, ``u`` (inputs, in port order) and ``y`` (outputs, in port order), which hold
every numeric port (Real, Float32, Integer, Int8..UInt32, Boolean as 0 / 1, Enumeration), and two
object arrays ``u_obj`` and ``y_obj`` for the ports whose values a double cannot hold exactly
(String, Binary, Int64, UInt64). The
master (:mod:`cosim.runtime.algorithm`) writes ``u``, calls :meth:`Block.evaluate` to refresh
feedthrough outputs at a communication point and :meth:`Block.step` to advance from ``t``
to ``t + h``, and reads ``y``. Blocks that can roll back implement :meth:`Block.save` /
:meth:`Block.restore` (one snapshot slot).

The block kinds, one module each in :mod:`cosim.runtime.blocks`: ``python`` (:class:`PythonBlock`),
``sources`` (:class:`TableSource`), ``fmi`` (:class:`FMUBlock`), ``model_exchange``
(:class:`ModelExchangeBlock`) and ``onnx`` (:class:`OnnxBlock`). The on-line identifier and the
NARX feedforward blocks live in :mod:`cosim.identification.blocks`, the controllers in
:mod:`cosim.control`.
"""

from __future__ import annotations

import enum
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

__all__ = ["Status", "Port", "PORT_TYPES", "StepDiscarded", "RollbackError", "FMUCallError", "Block"]

#: Port types (the FMI 2 and FMI 3 names) -> their family; ports connect within a family only,
#: and integer ports of the same integer type only ("Integer" is FMI 2's Int32, "Real" its Float64).
PORT_TYPES = {"Real": "float", "Float64": "float", "Float32": "float",
              "Integer": "Int32", "Int8": "Int8", "UInt8": "UInt8", "Int16": "Int16", "UInt16": "UInt16",
              "Int32": "Int32", "UInt32": "UInt32", "Int64": "Int64", "UInt64": "UInt64",
              "Boolean": "Boolean", "Enumeration": "Enumeration", "String": "String", "Binary": "Binary"}
#: Types carried in the object buffers ``u_obj`` / ``y_obj`` (a double holds them inexactly or not at all)
OBJECT_TYPES = frozenset({"Int64", "UInt64", "String", "Binary"})
_INT_RANGE = {"Int8": (-2 ** 7, 2 ** 7 - 1), "UInt8": (0, 2 ** 8 - 1), "Int16": (-2 ** 15, 2 ** 15 - 1),
              "UInt16": (0, 2 ** 16 - 1), "Int32": (-2 ** 31, 2 ** 31 - 1), "Integer": (-2 ** 31, 2 ** 31 - 1),
              "UInt32": (0, 2 ** 32 - 1), "Int64": (-2 ** 63, 2 ** 63 - 1), "UInt64": (0, 2 ** 64 - 1)}


class Status(enum.IntEnum):
    """Result of a block step, numbered as FMI's ``fmi2Status``; TERMINATED is the block's request to end the run."""

    OK = 0
    WARNING = 1
    DISCARD = 2
    ERROR = 3
    FATAL = 4
    #: not an FMI status: the block (an FMU's terminate request) ends the run cleanly at its time
    TERMINATED = 5


class RollbackError(RuntimeError):
    """A block was asked to save or restore its state but cannot (``can_rollback`` is False)."""


class StepDiscarded(Exception):
    """Raised by a Python block's ``updfcn`` to reject a step (the block returns DISCARD)."""


class FMUCallError(RuntimeError):
    """An FMI call returned a status above Warning.

    Parameters
    ----------
    block : str
        Name of the block.
    call : str
        FMI function name, e.g. ``"fmi2SetReal"``.
    status : int
        The returned status.
    message : str
        The FMU's last logged message (names the variable and value for a range error).
    """

    def __init__(self, block: str, call: str, status: int, message: str = ""):
        self.block = block
        self.call = call
        self.status = Status(status) if status in range(5) else status
        self.message = message
        label = self.status.name if isinstance(self.status, Status) else str(status)
        text = f"block {block!r}: {call} returned status {label} ({int(status)})"
        super().__init__(text + (f"; FMU log: {message}" if message else ""))


@dataclass(frozen=True)
class Port:
    """A named input or output of a block.

    Parameters
    ----------
    name : str
        Port name, unique within the block's inputs (or outputs); no ``.`` allowed.
    size : int
        Number of scalar values (>= 1).
    unit : str or tuple of str
        SI unit symbol (``"m"``, ``"N"``, ``"rad/s"``, ...); ``""`` for dimensionless /
        unspecified; a tuple gives one unit per element (e.g. a pose in m and rad).
    start : float or tuple of float
        Initial value(s) of an input before anything is connected to it (str for String ports,
        bytes for Binary ports, int for integer ports).
    type : str
        The FMI type of the values (a key of :data:`PORT_TYPES`); ``"Real"`` by default.

    Examples
    --------
    >>> Port("counter", type="Int32").family, Port("flag", type="Boolean").start
    ('Int32', (False,))
    """

    name: str
    size: int = 1
    unit: str | tuple[str, ...] = ""
    start: float | tuple[float, ...] = 0.0
    type: str = "Real"

    def __post_init__(self):
        if not isinstance(self.name, str) or not self.name or "." in self.name:
            raise ValueError(f"port name must be a non-empty string without '.', got {self.name!r}")
        if not isinstance(self.size, (int, np.integer)) or isinstance(self.size, bool) or self.size < 1:
            raise ValueError(f"port {self.name!r}: size must be an integer >= 1, got {self.size!r}")
        unit = self.unit
        if isinstance(unit, (tuple, list)):
            if len(unit) != self.size or not all(isinstance(x, str) for x in unit):
                raise ValueError(f"port {self.name!r}: a unit tuple needs {self.size} strings, got {unit!r}")
            unit = unit[0] if len(set(unit)) == 1 else tuple(unit)
        elif not isinstance(unit, str):
            raise ValueError(f"port {self.name!r}: unit must be a string or a tuple of strings, got {unit!r}")
        object.__setattr__(self, "unit", unit)
        if self.type not in PORT_TYPES:
            raise ValueError(f"port {self.name!r}: type must be one of {sorted(PORT_TYPES)}, got {self.type!r}")
        start = self.start
        if isinstance(start, (str, bytes)) or np.ndim(start) == 0:
            start = [start] * self.size
        start = list(start)
        if len(start) != self.size:
            raise ValueError(f"port {self.name!r}: {len(start)} start values for a port of size {self.size}")
        object.__setattr__(self, "start", tuple(_coerce(self.name, self.type, v) for v in start))

    @property
    def family(self) -> str:
        """What the port may connect to: ``"float"`` for every floating-point type, else its own type."""
        return PORT_TYPES[self.type]

    @property
    def is_object(self) -> bool:
        """Its values live in ``u_obj`` / ``y_obj`` (String, Binary, Int64, UInt64)."""
        return PORT_TYPES[self.type] in OBJECT_TYPES


def _coerce(name: str, type_: str, v):
    """One start value of a port of type ``type_`` as the Python value the buffers hold."""
    family = PORT_TYPES[type_]
    if family == "String":
        if not isinstance(v, str):
            v = "" if v is None or (isinstance(v, float) and v == 0.0) else v
        if not isinstance(v, str):
            raise ValueError(f"port {name!r}: a String start value must be a str, got {v!r}")
        return v
    if family == "Binary":
        if isinstance(v, str):
            v = bytes.fromhex(v)
        if not isinstance(v, (bytes, bytearray)):
            v = b"" if isinstance(v, float) and v == 0.0 else v
        if not isinstance(v, (bytes, bytearray)):
            raise ValueError(f"port {name!r}: a Binary start value must be bytes, got {v!r}")
        return bytes(v)
    if family == "Boolean":
        if isinstance(v, str):
            v = {"true": True, "false": False}.get(v.strip().lower(), v)
        if v not in (0, 1, True, False):
            raise ValueError(f"port {name!r}: a Boolean start value must be true or false, got {v!r}")
        return bool(v)
    if family == "float":
        return float(v)
    iv = int(v) if not isinstance(v, str) else int(v.strip())
    if iv != v if not isinstance(v, str) else False:
        raise ValueError(f"port {name!r}: an integer port needs integer start values, got {v!r}")
    lo, hi = _INT_RANGE.get(type_, (-2 ** 63, 2 ** 63 - 1))
    if not lo <= iv <= hi:
        raise ValueError(f"port {name!r}: start value {iv} is outside the range [{lo}, {hi}] of {type_}")
    return iv if family in OBJECT_TYPES else float(iv)


def _as_ports(ports, what: str, block: str) -> tuple[Port, ...]:
    out = []
    for p in ports:
        if isinstance(p, str):
            p = Port(p)
        if not isinstance(p, Port):
            raise ValueError(f"block {block!r}: {what} must be Port objects or names, got {p!r}")
        out.append(p)
    names = [p.name for p in out]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise ValueError(f"block {block!r}: duplicate {what} names {dup}")
    return tuple(out)


class Block:
    """Base class of all blocks.

    Parameters
    ----------
    name : str
        Block name (a signal is named ``"<block>.<port>"``); no ``.`` allowed.
    inputs, outputs : sequence of Port or str
        The ports; a plain string is a scalar, unit-less port.
    feedthrough : bool or mapping
        ``True``: every output depends directly on every input; ``False``: none does;
        a mapping ``{output: [input, ...]}`` lists the dependencies per output (absent
        outputs have none).
    rate : int
        The block steps every ``rate`` base steps (multi-rate); its outputs are held in between.

    Attributes
    ----------
    u, y : numpy.ndarray
        Flat input and output values in port order (allocated by :meth:`setup`).
    can_rollback : bool
        Whether :meth:`save` / :meth:`restore` are supported.
    """

    can_rollback = False
    #: Set by the master before a run: the block may be restored to a state before its current
    #: communication point (a Discard retry); FMU blocks pass it on to doStep.
    may_roll_back = False
    #: A sampling block (a discrete-time estimator or filter) uses its inputs at ``t_k`` only:
    #: Gauss-Seidel never refreshes them with values of ``t_{k+1}``.
    samples_inputs = False

    def __init__(self, name: str, inputs: Sequence = (), outputs: Sequence = (), *,
                 feedthrough: bool | Mapping[str, Iterable[str]] = True, rate: int = 1):
        if not isinstance(name, str) or not name or "." in name or name.strip() != name:
            raise ValueError(f"block name must be a non-empty string without '.' or spaces, got {name!r}")
        self.name = name
        self.inputs = _as_ports(inputs, "inputs", name)
        self.outputs = _as_ports(outputs, "outputs", name)
        if not isinstance(rate, (int, np.integer)) or isinstance(rate, bool) or rate < 1:
            raise ValueError(f"block {name!r}: rate must be an integer >= 1 (multiple of the base step), got {rate!r}")
        self.rate = int(rate)
        in_names = [p.name for p in self.inputs]
        out_names = [p.name for p in self.outputs]
        if feedthrough is True:
            ft = {o: frozenset(in_names) for o in out_names}
        elif feedthrough is False:
            ft = {o: frozenset() for o in out_names}
        elif isinstance(feedthrough, Mapping):
            ft = {o: frozenset() for o in out_names}
            for o, deps in feedthrough.items():
                if o not in ft:
                    raise ValueError(f"block {name!r}: feedthrough names unknown output {o!r}; outputs are {out_names}")
                deps = frozenset([deps] if isinstance(deps, str) else deps)
                unknown = sorted(deps - set(in_names))
                if unknown:
                    raise ValueError(f"block {name!r}: feedthrough of output {o!r} names unknown inputs {unknown}; "
                                     f"inputs are {in_names}")
                ft[o] = deps
        else:
            raise ValueError(f"block {name!r}: feedthrough must be True, False or a mapping output -> inputs, "
                             f"got {feedthrough!r}")
        self.feedthrough: dict[str, frozenset[str]] = ft
        self.in_slices = _slices(self.inputs)
        self.out_slices = _slices(self.outputs)
        self.n_u = sum(p.size for p in self.inputs if not p.is_object)
        self.n_y = sum(p.size for p in self.outputs if not p.is_object)
        self.u = np.array([v for p in self.inputs if not p.is_object for v in p.start], dtype=float)
        self.y = np.zeros(self.n_y)
        self.u_obj = np.array([None] * sum(p.size for p in self.inputs if p.is_object), dtype=object)
        self.y_obj = np.array([None] * sum(p.size for p in self.outputs if p.is_object), dtype=object)
        self.u_obj[:] = [v for p in self.inputs if p.is_object for v in p.start]

    @property
    def has_feedthrough(self) -> bool:
        """True when at least one output depends directly on an input."""
        return any(self.feedthrough.values())

    def input_port(self, name: str) -> Port:
        for p in self.inputs:
            if p.name == name:
                return p
        raise KeyError(name)

    def output_port(self, name: str) -> Port:
        for p in self.outputs:
            if p.name == name:
                return p
        raise KeyError(name)

    def in_buffer(self, port: str) -> np.ndarray:
        """The buffer holding input ``port`` at :attr:`in_slices` ``[port]`` (``u`` or ``u_obj``)."""
        return self.u_obj if self.input_port(port).is_object else self.u

    def out_buffer(self, port: str) -> np.ndarray:
        """The buffer holding output ``port`` at :attr:`out_slices` ``[port]`` (``y`` or ``y_obj``)."""
        return self.y_obj if self.output_port(port).is_object else self.y

    def _reset_inputs(self):
        self.u[:] = [v for p in self.inputs if not p.is_object for v in p.start]
        if self.u_obj.size:
            self.u_obj[:] = [v for p in self.inputs if p.is_object for v in p.start]

    # -- life cycle ---------------------------------------------------------------------------
    def setup(self, t0: float, h: float, n_steps: int) -> None:
        """Instantiate and initialise at ``t0``; afterwards ``y`` holds the outputs at ``t0``.

        ``h`` is the base step (s) and ``n_steps`` the number of base steps of the run.
        """

    def evaluate(self, t: float) -> None:
        """Refresh the feedthrough outputs in ``y`` from the current inputs ``u`` at time ``t``."""

    def step(self, t: float, h: float) -> int:
        """Advance from ``t`` to ``t + h`` (s) with the inputs held; return a :class:`Status`."""
        return Status.OK

    def save(self) -> None:
        """Store a snapshot of the internal state (one slot); :class:`RollbackError` if not supported."""
        raise RollbackError(f"block {self.name!r} ({type(self).__name__}) cannot roll back")

    def restore(self) -> None:
        """Return to the snapshot stored by :meth:`save`; :class:`RollbackError` if not supported."""
        raise RollbackError(f"block {self.name!r} ({type(self).__name__}) cannot roll back")

    def native_kernel(self):
        """The block's work as native code for the compiled run loop, or None (the loop calls the Python methods).

        Called after :meth:`setup`; see :class:`cosim.runtime.native.NativeKernel`. A kernel and the
        Python methods must share one state, so that either may be called between the other's calls.
        """
        return None

    def close(self) -> None:
        """Free every resource; safe to call more than once and after a failed setup."""

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False

    def __repr__(self):
        ins = ", ".join(f"{p.name}[{p.size}]" for p in self.inputs)
        outs = ", ".join(f"{p.name}[{p.size}]" for p in self.outputs)
        return f"{type(self).__name__}({self.name!r}: ({ins}) -> ({outs}), rate={self.rate})"


def _slices(ports) -> dict[str, slice]:
    """Each port's slice in its buffer: numeric ports in ``u`` / ``y``, the others in ``u_obj`` / ``y_obj``."""
    out, offset = {}, {False: 0, True: 0}
    for p in ports:
        i = offset[p.is_object]
        out[p.name] = slice(i, i + p.size)
        offset[p.is_object] = i + p.size
    return out
