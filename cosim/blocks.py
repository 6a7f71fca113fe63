"""The blocks of a co-simulation: one small interface over FMUs, ONNX models and Python code.

Every block has named input and output *ports* (name, size, unit), declares which outputs
depend directly on which inputs (direct feedthrough), and exposes its values as two flat
``float64`` arrays, ``u`` (inputs, in port order) and ``y`` (outputs, in port order). The
master (:mod:`cosim.master`) writes ``u``, calls :meth:`Block.evaluate` to refresh
feedthrough outputs at a communication point and :meth:`Block.step` to advance from ``t``
to ``t + h``, and reads ``y``. Blocks that can roll back implement :meth:`Block.save` /
:meth:`Block.restore` (one snapshot slot).

The block kinds:

* :class:`PythonBlock` -- python-control style ``updfcn(t, x, u, params)`` /
  ``outfcn(t, x, u, params)``, continuous (RK4) or discrete;
* :class:`TableSource` -- a sampled signal (e.g. the paper's trajectories) resampled once
  onto the master's time grid;
* :class:`FMUBlock` -- an FMI 2.0 / 3.0 co-simulation FMU through fmpy's ``FMU2Slave`` /
  ``FMU3Slave``, called through the raw ctypes functions with pre-allocated buffers that
  ``u`` and ``y`` share (no copy, no allocation per step);
* :class:`ModelExchangeBlock` -- an FMI 2.0 / 3.0 model-exchange FMU integrated by fixed-step
  RK4 over each macro step;
* :class:`ONNXBlock` -- an ONNX model evaluated by onnxruntime with bound input/output buffers.

The on-line identifier block and the NARX feedforward block, which wrap the estimator of
:mod:`cosim.narx`, live in :mod:`cosim.identifier_blocks`.
"""

from __future__ import annotations

import ctypes
import enum
import shutil
import tempfile
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = [
    "Status",
    "Port",
    "StepDiscarded",
    "RollbackError",
    "FMUCallError",
    "Block",
    "PythonBlock",
    "TableSource",
    "FMUBlock",
    "ModelExchangeBlock",
    "ONNXBlock",
    "fmu_ports",
]


class Status(enum.IntEnum):
    """Result of a block step, numbered as FMI's ``fmi2Status``."""

    OK = 0
    WARNING = 1
    DISCARD = 2
    ERROR = 3
    FATAL = 4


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
        Initial value(s) of an input before anything is connected to it.
    """

    name: str
    size: int = 1
    unit: str | tuple[str, ...] = ""
    start: float | tuple[float, ...] = 0.0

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
        start = np.broadcast_to(np.asarray(self.start, dtype=float), (self.size,))
        object.__setattr__(self, "start", tuple(float(v) for v in start))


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
        self.n_u = sum(p.size for p in self.inputs)
        self.n_y = sum(p.size for p in self.outputs)
        self.u = np.array([v for p in self.inputs for v in p.start], dtype=float)
        self.y = np.zeros(self.n_y)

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

    def _reset_inputs(self):
        self.u[:] = [v for p in self.inputs for v in p.start]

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
    out, i = {}, 0
    for p in ports:
        out[p.name] = slice(i, i + p.size)
        i += p.size
    return out


# ---------------------------------------------------------------------------------------------
class PythonBlock(Block):
    """A block defined by Python functions, in python-control's ``f(t, x, u, params)`` style.

    Parameters
    ----------
    name : str
        Block name.
    outfcn : callable
        ``outfcn(t, x, u, params) -> y``: outputs (flat, in output port order) from time (s),
        state ``x`` and flat inputs ``u`` (input port order).
    updfcn : callable, optional
        ``updfcn(t, x, u, params)``: the state derivative ``dx/dt`` (``kind="continuous"``,
        integrated by RK4 with ``substeps`` stages per block step) or the next state
        (``kind="discrete"``, applied once per block step). It may raise
        :class:`StepDiscarded` to reject a step (the block then returns DISCARD, state unchanged).
    inputs, outputs : sequence of Port or str
    x0 : array_like, optional
        Initial state (default: no state).
    params : dict, optional
        Passed unchanged to the functions.
    kind : {"continuous", "discrete"}
    substeps : int
        RK4 stages per block step (continuous only).
    feedthrough : bool or mapping
        Declared direct feedthrough (see :class:`Block`); default ``True``.
    rate : int
        Multiple of the base step.
    """

    can_rollback = True

    def __init__(self, name: str, *, outfcn: Callable, updfcn: Callable | None = None,
                 inputs: Sequence = (), outputs: Sequence = (), x0=None, params: dict | None = None,
                 kind: str = "continuous", substeps: int = 1,
                 feedthrough: bool | Mapping[str, Iterable[str]] = True, rate: int = 1):
        super().__init__(name, inputs, outputs, feedthrough=feedthrough, rate=rate)
        if not callable(outfcn):
            raise ValueError(f"block {name!r}: outfcn must be callable, got {outfcn!r}")
        if updfcn is not None and not callable(updfcn):
            raise ValueError(f"block {name!r}: updfcn must be callable or None, got {updfcn!r}")
        if kind not in ("continuous", "discrete"):
            raise ValueError(f"block {name!r}: kind must be 'continuous' or 'discrete', got {kind!r}")
        if not isinstance(substeps, int) or substeps < 1:
            raise ValueError(f"block {name!r}: substeps must be an integer >= 1, got {substeps!r}")
        self.x0 = np.zeros(0) if x0 is None else np.array(x0, dtype=float).ravel()
        if self.x0.size and updfcn is None:
            raise ValueError(f"block {name!r}: a state x0 of size {self.x0.size} needs an updfcn")
        self.outfcn, self.updfcn = outfcn, updfcn
        self.params = {} if params is None else dict(params)
        self.kind, self.substeps = kind, substeps
        self.x = self.x0.copy()
        self._saved = self.x0.copy()

    def _out(self, t):
        y = self.outfcn(t, self.x, self.u, self.params)
        self.y[:] = y

    def setup(self, t0, h, n_steps):
        self.x = self.x0.copy()
        self._reset_inputs()
        y = np.asarray(self.outfcn(t0, self.x, self.u, self.params), dtype=float).ravel()
        if y.shape != (self.n_y,):
            raise ValueError(f"block {self.name!r}: outfcn returned {y.shape[0]} values, "
                             f"expected {self.n_y} (outputs {[p.name for p in self.outputs]})")
        self.y[:] = y

    def evaluate(self, t):
        self._out(t)

    def step(self, t, h):
        if self.updfcn is not None:
            f, u, p = self.updfcn, self.u, self.params
            try:
                if self.kind == "discrete":
                    x = np.asarray(f(t, self.x, u, p), dtype=float)
                else:
                    x = self.x
                    n = self.substeps
                    dt = h / n
                    for j in range(n):
                        tj = t + j * dt
                        k1 = f(tj, x, u, p)
                        k2 = f(tj + 0.5 * dt, x + 0.5 * dt * k1, u, p)
                        k3 = f(tj + 0.5 * dt, x + 0.5 * dt * k2, u, p)
                        k4 = f(tj + dt, x + dt * k3, u, p)
                        x = x + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
            except StepDiscarded:
                return Status.DISCARD
            if x.shape != self.x.shape:
                raise ValueError(f"block {self.name!r}: updfcn returned a state of shape {x.shape}, "
                                 f"expected {self.x.shape}")
            self.x = x
        self._out(t + h)
        return Status.OK

    def save(self):
        self._saved = self.x.copy()

    def restore(self):
        self.x = self._saved.copy()


# ---------------------------------------------------------------------------------------------
class TableSource(Block):
    """A sampled signal, linearly interpolated once onto the master's grid ``t0 + k*h``.

    Parameters
    ----------
    name : str
    t : array_like, shape (N,)
        Strictly increasing sample times (s).
    signals : mapping of str to array_like
        Output port name -> samples of shape (N,) or (N, size).
    units : mapping of str to str, optional
        Output port name -> unit.

    Notes
    -----
    Outside ``[t[0], t[-1]]`` the end values are held. The output at base step ``k`` is the
    resampled row ``k``, so the block costs one row copy per step.
    """

    def __init__(self, name: str, t, signals: Mapping[str, object], *, units: Mapping[str, str] | None = None,
                 rate: int = 1):
        t = np.asarray(t, dtype=float)
        if t.ndim != 1 or t.size < 2 or np.any(np.diff(t) <= 0):
            raise ValueError(f"block {name!r}: t must be a strictly increasing 1-D array of >= 2 samples, "
                             f"got shape {t.shape}")
        units = dict(units or {})
        ports, data = [], []
        for key, v in signals.items():
            v = np.asarray(v, dtype=float)
            v = v[:, None] if v.ndim == 1 else v
            if v.ndim != 2 or v.shape[0] != t.size:
                raise ValueError(f"block {name!r}: signal {key!r} must have {t.size} rows, got shape {v.shape}")
            ports.append(Port(key, v.shape[1], units.pop(key, "")))
            data.append(v)
        if units:
            raise ValueError(f"block {name!r}: units given for unknown signals {sorted(units)}")
        super().__init__(name, (), ports, feedthrough=False, rate=rate)
        self.t_samples = t
        self.samples = np.hstack(data)
        self._grid = None
        self._t0 = 0.0
        self._h = 1.0

    def setup(self, t0, h, n_steps):
        tg = t0 + h * np.arange(n_steps + 1)
        self._grid = np.column_stack([np.interp(tg, self.t_samples, c) for c in self.samples.T])
        self._t0, self._h = t0, h
        self.y[:] = self._grid[0]

    def step(self, t, h):
        k = int(round((t + h - self._t0) / self._h))
        self.y[:] = self._grid[min(k, self._grid.shape[0] - 1)]
        return Status.OK


# ---------------------------------------------------------------------------------------------
def fmu_ports(model_description, groups: Mapping[str, Sequence[str]] | None = None):
    """Ports of an FMU from its model description.

    Parameters
    ----------
    model_description : fmpy.model_description.ModelDescription
    groups : mapping of str to list of str, optional
        Vector ports made of scalar variables, e.g. ``{"Qm": ["Qm_1", ..., "Qm_6"]}``; the
        remaining real inputs/outputs become scalar ports named after the variable.

    Returns
    -------
    inputs, outputs : tuple of Port
    in_vars, out_vars : list of ModelVariable
        The scalar variables in flat port order.
    feedthrough : dict
        Output port -> input ports, from ModelStructure (absent dependencies = all inputs).
    """
    groups = dict(groups or {})
    real = ("Real", "Float64")
    variables = {v.name: v for v in model_description.modelVariables}
    ins = [v for v in model_description.modelVariables if v.causality == "input" and v.type in real]
    outs = [v for v in model_description.modelVariables if v.causality == "output" and v.type in real]
    for port, names in groups.items():
        missing = [n for n in names if n not in variables]
        if missing:
            raise ValueError(f"FMU {model_description.modelName!r}: port {port!r} names unknown variables {missing}")
        other = [f"{n} ({variables[n].type})" for n in names if variables[n].type not in real]
        if other:
            raise ValueError(f"FMU {model_description.modelName!r}: port {port!r} groups non-Real variables {other}; "
                             "ports carry Real values only")

    def unit_of(v):
        if v.unit:
            return v.unit
        if v.declaredType is not None and getattr(v.declaredType, "unit", None):
            return v.declaredType.unit
        return ""

    def build(vs, causality):
        taken = {}
        for port, names in groups.items():
            kinds = {variables[n].causality for n in names}
            if kinds == {causality}:
                for n in names:
                    taken[n] = port
            elif causality in kinds:
                raise ValueError(f"FMU {model_description.modelName!r}: port {port!r} mixes causalities {sorted(kinds)}")
        ports, flat, var_port = [], [], {}
        done = set()
        for v in vs:
            if v.name in taken:
                port = taken[v.name]
                if port in done:
                    continue
                done.add(port)
                members = [variables[n] for n in groups[port]]
                units = tuple(unit_of(m) for m in members)
                start = tuple(float(m.start) if m.start not in (None, "") else 0.0 for m in members)
                ports.append(Port(port, len(members), units, start))
                flat.extend(members)
                for m in members:
                    var_port[m.name] = port
            else:
                start = float(v.start) if v.start not in (None, "") else 0.0
                ports.append(Port(v.name, 1, unit_of(v), start))
                flat.append(v)
                var_port[v.name] = v.name
        return tuple(ports), flat, var_port

    inputs, in_vars, in_port = build(ins, "input")
    outputs, out_vars, out_port = build(outs, "output")
    all_inputs = frozenset(p.name for p in inputs)
    ft = {p.name: set() for p in outputs}
    declared = {u.variable.name: u for u in model_description.outputs}
    for v in out_vars:
        unk = declared.get(v.name)
        if unk is None or unk.dependencies is None:
            ft[out_port[v.name]] |= all_inputs
        else:
            ft[out_port[v.name]] |= {in_port[d.name] for d in unk.dependencies if d.name in in_port}
    return inputs, outputs, in_vars, out_vars, {k: frozenset(s) for k, s in ft.items()}


class _FMUBase(Block):
    """Shared FMU handling: extraction, variables, parameters, freeing."""

    def __init__(self, path, name, ports, parameters, rate, interface):
        from fmpy import read_model_description

        self.path = Path(path)
        if not self.path.is_file():
            raise FileNotFoundError(f"FMU file {str(self.path)!r} does not exist")
        md = read_model_description(str(self.path))
        self.model_description = md
        self.fmi_version = int(md.fmiVersion.split(".")[0])
        if self.fmi_version not in (2, 3):
            raise ValueError(f"FMU {str(self.path)!r}: FMI version must be 2.x or 3.x, got {md.fmiVersion}")
        kind = md.coSimulation if interface == "cs" else md.modelExchange
        if kind is None:
            raise ValueError(f"FMU {str(self.path)!r} ({md.modelName}) does not support "
                             f"{'co-simulation' if interface == 'cs' else 'model exchange'}")
        self._kind = kind
        name = md.modelName if name is None else name
        inputs, outputs, in_vars, out_vars, ft = fmu_ports(md, ports)
        super().__init__(name, inputs, outputs, feedthrough=ft, rate=rate)
        self.port_variables: dict[str, list[str]] = {}
        for ports_, vars_ in ((inputs, in_vars), (outputs, out_vars)):
            i = 0
            for port in ports_:
                self.port_variables[port.name] = [v.name for v in vars_[i:i + port.size]]
                i += port.size
        self._in_vr = [v.valueReference for v in in_vars]
        self._out_vr = [v.valueReference for v in out_vars]
        self.parameters = dict(parameters or {})
        variables = {v.name: v for v in md.modelVariables}
        for key in self.parameters:
            v = variables.get(key)
            if v is None or not (v.causality == "parameter" or (v.causality == "local" and v.initial == "exact")
                                 or (v.causality == "output" and v.initial == "exact")):
                allowed = sorted(v.name for v in md.modelVariables if v.causality == "parameter")
                raise ValueError(f"block {name!r}: {key!r} is not a parameter or a state start value of "
                                 f"{md.modelName}; parameters are {allowed}")
        # FMI 2 value references are unique per base type only: each parameter goes through the
        # setter of its own type, and types without one here are refused by name
        setter_type = {"Real": "real", "Float64": "real", "Integer": "int", "Int32": "int", "Boolean": "bool"}
        if md.fmiVersion.startswith("2"):
            setter_type["Enumeration"] = "int"
        by_type: dict[str, list] = {"real": [], "int": [], "bool": []}
        for k, v in self.parameters.items():
            t = setter_type.get(variables[k].type)
            if t is None:
                raise ValueError(f"block {name!r}: parameter {k!r} has type {variables[k].type}, which this block "
                                 "cannot set (Real/Float64, Integer/Int32 and Boolean are supported)")
            if t == "int" and (isinstance(v, bool) or int(v) != v):
                raise ValueError(f"block {name!r}: parameter {k!r} is an integer, got {v!r}")
            if t == "bool" and not isinstance(v, (bool, np.bool_)) and v not in (0, 1):
                raise ValueError(f"block {name!r}: parameter {k!r} is a Boolean, got {v!r}")
            by_type[t].append((variables[k].valueReference, {"real": float, "int": int, "bool": bool}[t](v)))
        self._param_vr, self._param_val = [vr for vr, _ in by_type["real"]], [x for _, x in by_type["real"]]
        self._iparam_vr, self._iparam_val = [vr for vr, _ in by_type["int"]], [x for _, x in by_type["int"]]
        self._bparam_vr, self._bparam_val = [vr for vr, _ in by_type["bool"]], [x for _, x in by_type["bool"]]
        self.integer_parameters = frozenset(k for k in self.parameters if setter_type[variables[k].type] == "int")
        self.boolean_parameters = frozenset(k for k in self.parameters if setter_type[variables[k].type] == "bool")
        self.can_rollback = bool(kind.canGetAndSetFMUstate)
        self._unzip = None
        self._fmu = None
        self.log: list[tuple[int, str]] = []
        self._instantiated = False
        self._initialized = False
        self._fatal = False
        # ctypes buffers shared with the numpy views u and y: the master writes u in place
        self._u_c = (ctypes.c_double * max(self.n_u, 1))()
        self._y_c = (ctypes.c_double * max(self.n_y, 1))()
        self.u = np.ctypeslib.as_array(self._u_c)[: self.n_u]
        self.y = np.ctypeslib.as_array(self._y_c)[: self.n_y]
        self._reset_inputs()
        self._in_vr_c = (ctypes.c_uint * max(self.n_u, 1))(*self._in_vr)
        self._out_vr_c = (ctypes.c_uint * max(self.n_y, 1))(*self._out_vr)

    def _set_parameters(self):
        fn = self._fmu._functions
        v2 = self.fmi_version == 2
        for vrs, vals, ctype, call in ((self._param_vr, self._param_val, ctypes.c_double,
                                        "fmi2SetReal" if v2 else "fmi3SetFloat64"),
                                       (self._iparam_vr, self._iparam_val, ctypes.c_int,
                                        "fmi2SetInteger" if v2 else "fmi3SetInt32"),
                                       (self._bparam_vr, self._bparam_val, ctypes.c_int if v2 else ctypes.c_bool,
                                        "fmi2SetBoolean" if v2 else "fmi3SetBoolean")):
            if vrs:
                n = len(vrs)
                vr = (ctypes.c_uint * n)(*vrs)
                val = (ctype * n)(*vals)
                st = fn[call](self._c, vr, n, val) if v2 else fn[call](self._c, vr, n, val, n)
                self._check(call, st)

    def _log_fmi2(self, env, instance, status, category, message):
        self._record_log(status, category, message)

    def _log_fmi3(self, env, status, category, message):
        self._record_log(status, category, message)

    def _record_log(self, status, category, message):
        text = message.decode("utf-8", "replace") if isinstance(message, bytes) else str(message)
        self.log.append((int(status), text))
        del self.log[:-50]  # keep the last messages only

    def last_message(self) -> str:
        """The FMU's last logged message with a status above OK ('' if none)."""
        for status, text in reversed(self.log):
            if status > Status.OK:
                return text
        return ""

    def _instantiate(self, fmu):
        """Instantiate with a logger that keeps the FMU's messages in :attr:`log` (quoted in errors).

        FMI 2 messages are kept as the FMU passes them: printf-style arguments are not expanded.
        """
        self.log = []
        if self.fmi_version == 2:
            from fmpy import calloc, free
            from fmpy.fmi2 import (fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                                   fmi2CallbackFunctions, fmi2CallbackLoggerTYPE)

            cb = fmi2CallbackFunctions()
            cb.logger = fmi2CallbackLoggerTYPE(self._log_fmi2)
            cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
            cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
            # fmpy.logging.addLoggerProxy is not used on purpose: it stores the callback in one
            # process-wide C variable, which would outlive this block (and crash later loggers)
            self._callbacks = cb
            fmu.instantiate(callbacks=cb)
        else:
            fmu.instantiate(logMessage=self._log_fmi3)
        self._instantiated = True

    def _check(self, call, status):
        if status > Status.WARNING:
            if status >= Status.FATAL:
                self._fatal = True
            raise FMUCallError(self.name, call, status, self.last_message())

    def _open(self, cls):
        from fmpy import extract

        self._unzip = tempfile.mkdtemp(prefix=f"cosim_{self.name}_")
        extract(str(self.path), self._unzip)
        md = self.model_description
        self._fmu = cls(guid=md.guid, modelIdentifier=self._kind.modelIdentifier,
                        unzipDirectory=self._unzip, instanceName=self.name)
        return self._fmu

    def close(self):
        fmu, self._fmu = self._fmu, None
        try:
            if fmu is not None:
                try:
                    if self._initialized and not self._fatal:
                        fmu.terminate()
                finally:
                    try:
                        if self._instantiated and not self._fatal:
                            fmu.freeInstance()
                        else:
                            fmu.freeLibrary()
                    except Exception:
                        pass
        finally:
            self._initialized = self._instantiated = False
            if self._unzip is not None:
                shutil.rmtree(self._unzip, ignore_errors=True)
                self._unzip = None


class FMUBlock(_FMUBase):
    """An FMI 2.0 or 3.0 co-simulation FMU.

    Parameters
    ----------
    path : path-like
        The ``.fmu`` file.
    name : str, optional
        Block name (default: the model name).
    ports : mapping of str to list of str, optional
        Vector ports grouped from scalar variables (see :func:`fmu_ports`).
    parameters : mapping of str to float, optional
        Values of parameters and start values of states (``initial="exact"``), set before
        initialisation.
    rate : int
        Multiple of the base step.

    Notes
    -----
    The direct feedthrough is read from ``ModelStructure/Outputs`` (an output without a
    ``dependencies`` attribute depends on every input). Rollback is available when the FMU
    declares ``canGetAndSetFMUstate``. Every FMI status above Warning raises
    :class:`FMUCallError`, except the DISCARD / ERROR / FATAL of ``DoStep``, which
    :meth:`step` returns to the master.
    """

    def __init__(self, path, name: str | None = None, *, ports: Mapping[str, Sequence[str]] | None = None,
                 parameters: Mapping[str, float] | None = None, rate: int = 1):
        super().__init__(path, name, ports, parameters, rate, "cs")
        self._state = ctypes.c_void_p()

    def setup(self, t0, h, n_steps):
        from fmpy.fmi2 import FMU2Slave
        from fmpy.fmi3 import FMU3Slave

        self._reset_inputs()
        fmu = self._open(FMU2Slave if self.fmi_version == 2 else FMU3Slave)
        fn = fmu._functions
        self._instantiate(fmu)
        self._c = fmu.component
        self._state = ctypes.c_void_p()
        if self.fmi_version == 2:
            self._set = fn["fmi2SetReal"]
            self._get = fn["fmi2GetReal"]
            self._do = fn["fmi2DoStep"]
            self._bind_calls()
            self._check("fmi2SetupExperiment", fn["fmi2SetupExperiment"](self._c, 0, 0.0, t0, 0, 0.0))
            self._set_parameters()
            self._check("fmi2EnterInitializationMode", fn["fmi2EnterInitializationMode"](self._c))
            self._initialized = True
            self._set_inputs()
            self._check("fmi2ExitInitializationMode", fn["fmi2ExitInitializationMode"](self._c))
        else:
            self._set = fn["fmi3SetFloat64"]
            self._get = fn["fmi3GetFloat64"]
            self._do = fn["fmi3DoStep"]
            self._bind_calls()
            self._flags = [ctypes.c_bool() for _ in range(3)]
            self._last = ctypes.c_double()
            self._flag_refs = [ctypes.byref(f) for f in self._flags] + [ctypes.byref(self._last)]
            self._set_parameters()
            self._check("fmi3EnterInitializationMode",
                        fn["fmi3EnterInitializationMode"](self._c, False, 0.0, t0, False, 0.0))
            self._initialized = True
            self._set_inputs()
            self._check("fmi3ExitInitializationMode", fn["fmi3ExitInitializationMode"](self._c))
        self._get_outputs()

    def _bind_calls(self):
        """Pre-build the argument tuples of the per-step calls (no branching, no allocation per step)."""
        v3 = self.fmi_version == 3  # fmi3Get/SetFloat64 also take the number of values
        self._set_args = (self._c, self._in_vr_c, self.n_u, self._u_c) + ((self.n_u,) if v3 else ())
        self._get_args = (self._c, self._out_vr_c, self.n_y, self._y_c) + ((self.n_y,) if v3 else ())
        self._set_name = "fmi2SetReal" if self.fmi_version == 2 else "fmi3SetFloat64"
        self._get_name = "fmi2GetReal" if self.fmi_version == 2 else "fmi3GetFloat64"

    def _set_inputs(self):
        if self.n_u:
            st = self._set(*self._set_args)
            if st > 1:
                self._check(self._set_name, st)

    def _get_outputs(self):
        if self.n_y:
            st = self._get(*self._get_args)
            if st > 1:
                self._check(self._get_name, st)

    def evaluate(self, t):
        self._set_inputs()
        self._get_outputs()

    def step(self, t, h):
        self._set_inputs()
        no_set_prior = not self.may_roll_back
        if self.fmi_version == 2:
            st = self._do(self._c, t, h, int(no_set_prior))
        else:
            r = self._flag_refs
            st = self._do(self._c, t, h, no_set_prior, r[0], r[1], r[2], r[3])
            if st <= 1 and self._flags[1].value:
                return Status.ERROR  # the FMU asked to terminate the simulation
        if st >= Status.FATAL:
            self._fatal = True
        if st > 1:
            return Status(st) if st in range(5) else Status.ERROR
        self._get_outputs()
        return Status(st)

    def save(self):
        if not self.can_rollback:
            super().save()
        call = "fmi2GetFMUstate" if self.fmi_version == 2 else "fmi3GetFMUState"
        self._check(call, self._fmu._functions[call](self._c, ctypes.byref(self._state)))

    def restore(self):
        if not self.can_rollback:
            super().restore()
        call = "fmi2SetFMUstate" if self.fmi_version == 2 else "fmi3SetFMUState"
        self._check(call, self._fmu._functions[call](self._c, self._state))
        self._get_outputs()

    def close(self):
        if self._fmu is not None and self._state.value and not self._fatal:
            call = "fmi2FreeFMUstate" if self.fmi_version == 2 else "fmi3FreeFMUState"
            try:
                self._fmu._functions[call](self._c, ctypes.byref(self._state))
            except Exception:
                pass
        self._state = ctypes.c_void_p()
        super().close()


class ModelExchangeBlock(_FMUBase):
    """An FMI 2.0 or 3.0 model-exchange FMU integrated by fixed-step RK4.

    Parameters
    ----------
    path : path-like
    name : str, optional
    ports, parameters, rate
        As for :class:`FMUBlock`.
    substeps : int
        RK4 steps per block step.

    Notes
    -----
    State events and time events are not handled: an FMU that declares event indicators is
    refused at construction. Rollback copies the continuous state vector.
    """

    can_rollback = True

    def __init__(self, path, name: str | None = None, *, ports: Mapping[str, Sequence[str]] | None = None,
                 parameters: Mapping[str, float] | None = None, rate: int = 1, substeps: int = 1):
        super().__init__(path, name, ports, parameters, rate, "me")
        self.can_rollback = True
        if not isinstance(substeps, int) or substeps < 1:
            raise ValueError(f"block {self.name!r}: substeps must be an integer >= 1, got {substeps!r}")
        self.substeps = substeps
        md = self.model_description
        if md.numberOfEventIndicators:
            raise ValueError(f"block {self.name!r}: model-exchange FMU {md.modelName} declares "
                             f"{md.numberOfEventIndicators} event indicators; events are not supported, "
                             "use its co-simulation interface (FMUBlock)")
        self.n_x = len(md.derivatives)
        self._x_c = (ctypes.c_double * max(self.n_x, 1))()
        self._dx_c = (ctypes.c_double * max(self.n_x, 1))()
        self._x = np.ctypeslib.as_array(self._x_c)[: self.n_x]
        self._dx = np.ctypeslib.as_array(self._dx_c)[: self.n_x]
        self._saved = np.zeros(self.n_x)

    def setup(self, t0, h, n_steps):
        from fmpy.fmi2 import FMU2Model, fmi2EventInfo
        from fmpy.fmi3 import FMU3Model

        self._reset_inputs()
        v2 = self.fmi_version == 2
        fmu = self._open(FMU2Model if v2 else FMU3Model)
        fn = fmu._functions
        self._instantiate(fmu)
        self._c = fmu.component
        p = "fmi2" if v2 else "fmi3"
        self._set = fn["fmi2SetReal" if v2 else "fmi3SetFloat64"]
        self._get = fn["fmi2GetReal" if v2 else "fmi3GetFloat64"]
        self._set_time = fn[p + "SetTime"]
        self._set_x = fn[p + "SetContinuousStates"]
        self._get_dx = fn[p + "GetDerivatives" if v2 else "fmi3GetContinuousStateDerivatives"]
        self._completed = None if self.model_description.modelExchange.completedIntegratorStepNotNeeded \
            else fn[p + "CompletedIntegratorStep"]
        self._event_flags = (ctypes.c_int(), ctypes.c_int()) if v2 else (ctypes.c_bool(), ctypes.c_bool())
        if v2:
            self._check("fmi2SetupExperiment", fn["fmi2SetupExperiment"](self._c, 0, 0.0, t0, 0, 0.0))
        self._set_parameters()
        if v2:
            self._check("fmi2EnterInitializationMode", fn["fmi2EnterInitializationMode"](self._c))
        else:
            self._check("fmi3EnterInitializationMode",
                        fn["fmi3EnterInitializationMode"](self._c, False, 0.0, t0, False, 0.0))
        self._initialized = True
        self._set_inputs()
        self._check(p + "ExitInitializationMode", fn[p + "ExitInitializationMode"](self._c))
        if v2:
            info = fmi2EventInfo()
            info.newDiscreteStatesNeeded = 1
            while info.newDiscreteStatesNeeded and not info.terminateSimulation:
                self._check("fmi2NewDiscreteStates", fn["fmi2NewDiscreteStates"](self._c, ctypes.byref(info)))
            self._check("fmi2EnterContinuousTimeMode", fn["fmi2EnterContinuousTimeMode"](self._c))
        else:
            flags = [ctypes.c_bool() for _ in range(5)]
            nxt = ctypes.c_double()
            flags[0].value = True
            while flags[0].value:
                self._check("fmi3UpdateDiscreteStates", fn["fmi3UpdateDiscreteStates"](
                    self._c, *[ctypes.byref(f) for f in flags], ctypes.byref(nxt)))
            self._check("fmi3EnterContinuousTimeMode", fn["fmi3EnterContinuousTimeMode"](self._c))
        if self.n_x:
            call = p + "GetContinuousStates"
            self._check(call, fn[call](self._c, self._x_c, self.n_x))
        self._get_outputs()

    def _set_inputs(self):
        if self.n_u:
            args = (self._c, self._in_vr_c, self.n_u, self._u_c) + (() if self.fmi_version == 2 else (self.n_u,))
            self._check("SetReal", self._set(*args))

    def _get_outputs(self):
        if self.n_y:
            args = (self._c, self._out_vr_c, self.n_y, self._y_c) + (() if self.fmi_version == 2 else (self.n_y,))
            self._check("GetReal", self._get(*args))

    def _deriv(self, t, x):
        self._check("SetTime", self._set_time(self._c, t))
        self._x[:] = x
        self._check("SetContinuousStates", self._set_x(self._c, self._x_c, self.n_x))
        self._check("GetDerivatives", self._get_dx(self._c, self._dx_c, self.n_x))
        return self._dx.copy()

    def evaluate(self, t):
        self._set_inputs()
        self._get_outputs()

    def step(self, t, h):
        self._set_inputs()
        if self.n_x:
            x = self._x.copy()
            n = self.substeps
            dt = h / n
            for j in range(n):
                tj = t + j * dt
                k1 = self._deriv(tj, x)
                k2 = self._deriv(tj + 0.5 * dt, x + 0.5 * dt * k1)
                k3 = self._deriv(tj + 0.5 * dt, x + 0.5 * dt * k2)
                k4 = self._deriv(tj + dt, x + dt * k3)
                x = x + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
                self._x[:] = x
                self._check("SetTime", self._set_time(self._c, t + (j + 1) * dt))
                self._check("SetContinuousStates", self._set_x(self._c, self._x_c, self.n_x))
                self._completed_step(t + (j + 1) * dt)
        else:
            self._check("SetTime", self._set_time(self._c, t + h))
            self._completed_step(t + h)
        self._get_outputs()
        return Status.OK

    def _completed_step(self, t):
        """fmiCompletedIntegratorStep after an accepted integrator step, unless the FMU declares it not needed."""
        if self._completed is None:
            return
        event, terminate = self._event_flags
        call = "fmi2CompletedIntegratorStep" if self.fmi_version == 2 else "fmi3CompletedIntegratorStep"
        # the block restores x itself (SetContinuousStates), never an FMU state: no SetFMUstate follows
        self._check(call, self._completed(self._c, 1 if self.fmi_version == 2 else True,
                                          ctypes.byref(event), ctypes.byref(terminate)))
        if terminate.value:
            raise FMUCallError(self.name, call, Status.ERROR, f"the FMU asked to terminate the simulation at "
                                                             f"t = {t:.6g} s")
        if event.value:
            raise FMUCallError(self.name, call, Status.ERROR, f"the FMU asks for event mode at t = {t:.6g} s; "
                                                             "model-exchange FMUs with events are not supported")

    def save(self):
        self._saved = self._x.copy()

    def restore(self):
        self._x[:] = self._saved
        if self.n_x:
            self._check("SetContinuousStates", self._set_x(self._c, self._x_c, self.n_x))
        self._get_outputs()


# ---------------------------------------------------------------------------------------------
class ONNXBlock(Block):
    """An ONNX model evaluated by onnxruntime at every communication point (direct feedthrough).

    Parameters
    ----------
    path : path-like
        The ``.onnx`` file.
    name : str
    units : mapping of str to str, optional
        Port name -> unit (ports are the model's float inputs / outputs, sized by their shape
        without the batch dimension of size 1).

    Notes
    -----
    Inputs and outputs are bound once (``IOBinding``) to numpy buffers that share memory with
    ``u`` and ``y``, so one evaluation is one ``run_with_iobinding`` call.
    """

    def __init__(self, path, name: str, *, units: Mapping[str, str] | None = None, rate: int = 1):
        import onnxruntime as ort

        self.path = Path(path)
        if not self.path.is_file():
            raise FileNotFoundError(f"ONNX file {str(self.path)!r} does not exist")
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = 1
        opts.inter_op_num_threads = 1
        self._session = ort.InferenceSession(str(self.path), opts, providers=["CPUExecutionProvider"])
        units = dict(units or {})

        def ports(items):
            out, shapes = [], []
            for it in items:
                if it.type != "tensor(float)" and it.type != "tensor(double)":
                    raise ValueError(f"ONNX model {str(self.path)!r}: {it.name} has type {it.type}, expected float tensors")
                shape = [d if isinstance(d, int) else 1 for d in it.shape]
                out.append(Port(it.name, int(np.prod(shape)) or 1, units.pop(it.name, "")))
                shapes.append((shape, np.float32 if it.type == "tensor(float)" else np.float64))
            return out, shapes

        ins, self._in_shapes = ports(self._session.get_inputs())
        outs, self._out_shapes = ports(self._session.get_outputs())
        if units:
            raise ValueError(f"block {name!r}: units given for unknown ONNX inputs/outputs {sorted(units)}")
        super().__init__(name, ins, outs, feedthrough=True, rate=rate)
        self._bind()

    def _bind(self):
        import onnxruntime as ort

        # OrtValues made from numpy arrays share their memory, so the bound buffers are
        # filled and read in place.
        self._binding = self._session.io_binding()
        self._in_bufs, self._out_bufs = [], []
        for p, (shape, dt) in zip(self.inputs, self._in_shapes):
            buf = np.zeros(shape, dtype=dt)
            self._in_bufs.append((self.in_slices[p.name], buf.reshape(-1)))
            self._binding.bind_ortvalue_input(p.name, ort.OrtValue.ortvalue_from_numpy(buf))
        for p, (shape, dt) in zip(self.outputs, self._out_shapes):
            buf = np.zeros(shape, dtype=dt)
            self._out_bufs.append((self.out_slices[p.name], buf.reshape(-1)))
            self._binding.bind_ortvalue_output(p.name, ort.OrtValue.ortvalue_from_numpy(buf))

    def setup(self, t0, h, n_steps):
        self._reset_inputs()
        self.evaluate(t0)

    def evaluate(self, t):
        u, y = self.u, self.y
        for sl, buf in self._in_bufs:
            buf[:] = u[sl]
        self._session.run_with_iobinding(self._binding)
        for sl, buf in self._out_bufs:
            y[sl] = buf

    def step(self, t, h):
        return Status.OK
