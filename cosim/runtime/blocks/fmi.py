"""Co-simulation FMU blocks: FMI 2.0 / 3.0 loaded by fmpy, stepped by one native call, ports of every type from the
model description."""

from __future__ import annotations

import ctypes
import shutil
import tempfile
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

import numpy as np

from cosim.runtime.blocks.base import PORT_TYPES, Block, FMUCallError, Port, Status, _coerce
from cosim.runtime.blocks.fmi_calls import FmiCalls, ValueType, calls_for

__all__ = ["FMUBlock", "fmu_ports", "variable_sizes", "UnsupportedFeature"]


class UnsupportedFeature(ValueError):
    """An FMU needs a feature this master does not offer; the message names the feature and the variables."""


def _unit_of(v) -> str:
    if v.unit:
        return v.unit
    if v.declaredType is not None and getattr(v.declaredType, "unit", None):
        return v.declaredType.unit
    return ""


def _refuse_clocks(md) -> None:
    clocks = [v.name for v in md.modelVariables if v.type == "Clock"]
    if clocks:
        only = " (its only interface is scheduled execution)" if md.scheduledExecution is not None \
            and md.coSimulation is None and md.modelExchange is None else ""
        raise UnsupportedFeature(f"FMU {md.modelName!r} declares clocks {clocks}{only}: clocked variables need FMI 3 "
                                 "scheduled execution or clock activation in event mode, which this master does not "
                                 "offer")


def variable_sizes(md, parameters: Mapping | None = None) -> dict[str, int]:
    """Number of scalar values of every variable (FMI 3 arrays: the product of their dimensions).

    A dimension given by a structural parameter takes the value in ``parameters`` if there is
    one, else the parameter's start value.
    """
    parameters = dict(parameters or {})
    by_vr = {}
    for v in md.modelVariables:
        by_vr.setdefault(v.valueReference, v)
    sizes = {}
    for v in md.modelVariables:
        n = 1
        for d in getattr(v, "dimensions", None) or []:
            if d.start not in (None, ""):
                n *= int(d.start)
                continue
            ref = by_vr.get(d.valueReference)
            if ref is None:
                raise ValueError(f"FMU {md.modelName!r}: variable {v.name!r} has a dimension given by the "
                                 f"unknown value reference {d.valueReference}")
            val = parameters.get(ref.name, ref.start)
            n *= int(_split(val)[0])
        sizes[v.name] = n
    return sizes


def _split(text) -> list:
    """The values of a start attribute: FMI 3 writes arrays as space-separated values."""
    if isinstance(text, str):
        return text.split()
    return list(np.ravel(text))


def _start_values(v, size: int, type_: str):
    family = PORT_TYPES[type_]
    if v.start in (None, ""):
        return {"String": "", "Binary": b""}.get(family, 0)
    if family == "String":
        return v.start
    values = _split(v.start)
    if len(values) == size:
        return values[0] if size == 1 else values
    # an array resized by a structural parameter: the declared start values no longer fit it
    return values[0] if len(values) == 1 else 0


def fmu_ports(model_description, groups: Mapping[str, Sequence[str]] | None = None,
              parameters: Mapping | None = None):
    """Ports of an FMU from its model description: one per input / output variable of any type.

    Parameters
    ----------
    model_description : fmpy.model_description.ModelDescription
    groups : mapping of str to list of str, optional
        Vector ports made of scalar variables of one type, e.g. ``{"Qm": ["Qm_1", ..., "Qm_6"]}``;
        the remaining inputs/outputs become ports named after the variable (an FMI 3 array
        variable is one port of the array's size, its values in row-major order).
    parameters : mapping, optional
        Values of structural parameters that size arrays.

    Returns
    -------
    inputs, outputs : tuple of Port
        Real / Float64 ports first (so that they fill ``u`` / ``y`` in one block), then the others.
    in_vars, out_vars : list of (ModelVariable, int)
        The variables and their number of values, in flat port order.
    feedthrough : dict
        Output port -> input ports, from ModelStructure (absent dependencies = all inputs).

    Raises
    ------
    UnsupportedFeature
        The FMU declares clocks.
    """
    md = model_description
    _refuse_clocks(md)
    groups = dict(groups or {})
    sizes = variable_sizes(md, parameters)
    variables = {v.name: v for v in md.modelVariables}
    for port, names in groups.items():
        missing = [n for n in names if n not in variables]
        if missing:
            raise ValueError(f"FMU {md.modelName!r}: port {port!r} names unknown variables {missing}")
        other = [f"{n} ({variables[n].causality})" for n in names if variables[n].causality not in ("input", "output")]
        if other:
            raise ValueError(f"FMU {md.modelName!r}: port {port!r} groups variables that are not inputs or outputs "
                             f"{other}; set parameters with parameters=")
        types = sorted({variables[n].type for n in names})
        if len(types) > 1:
            listing = [f"{n} ({variables[n].type})" for n in names]
            raise ValueError(f"FMU {md.modelName!r}: port {port!r} groups variables of different types {listing}; "
                             "a port carries values of one type")
        arrays = [n for n in names if sizes[n] != 1 or getattr(variables[n], "dimensions", None)]
        if arrays:
            raise ValueError(f"FMU {md.modelName!r}: port {port!r} groups array variables {arrays}; an array is a "
                             "port of its own")

    def build(causality):
        taken = {}
        for port, names in groups.items():
            kinds = {variables[n].causality for n in names}
            if kinds == {causality}:
                for n in names:
                    taken[n] = port
            elif causality in kinds:
                raise ValueError(f"FMU {md.modelName!r}: port {port!r} mixes causalities {sorted(kinds)}")
        entries, done = [], set()
        for v in md.modelVariables:
            if v.causality != causality:
                continue
            if v.name in taken:
                port = taken[v.name]
                if port in done:
                    continue
                done.add(port)
                members = [variables[n] for n in groups[port]]
                units = tuple(_unit_of(m) for m in members)
                start = [_start_values(m, 1, m.type) for m in members]
                entries.append((Port(port, len(members), units, start, type=v.type), [(m, 1) for m in members]))
            else:
                n = sizes[v.name]
                entries.append((Port(v.name, n, _unit_of(v) if PORT_TYPES[v.type] == "float" else "",
                                     _start_values(v, n, v.type), type=v.type), [(v, n)]))
        # the Real / Float64 ports first: their values are one contiguous block of u / y
        entries.sort(key=lambda e: e[0].type not in ("Real", "Float64"))
        ports = tuple(p for p, _ in entries)
        flat = [m for _, ms in entries for m in ms]
        var_port = {m.name: p.name for p, ms in entries for m, _ in ms}
        return ports, flat, var_port

    inputs, in_vars, in_port = build("input")
    outputs, out_vars, out_port = build("output")
    all_inputs = frozenset(p.name for p in inputs)
    ft = {p.name: set() for p in outputs}
    declared = {u.variable.name: u for u in md.outputs}
    for v, _ in out_vars:
        unk = declared.get(v.name)
        if unk is None or unk.dependencies is None:
            ft[out_port[v.name]] |= all_inputs
        else:
            ft[out_port[v.name]] |= {in_port[d.name] for d in unk.dependencies if d.name in in_port}
    return inputs, outputs, in_vars, out_vars, {k: frozenset(s) for k, s in ft.items()}


class _Channel:
    """The values of one FMI type crossing the C interface in one direction, bound once.

    ``positions`` index the block's buffer (``u``/``y`` or ``u_obj``/``y_obj``); the values go
    through a ctypes array of the type's C type.
    """

    def __init__(self, calls: FmiCalls, vt: ValueType, variables, buffer, positions, c, fn, setter: bool):
        self.vt, self.buffer, self.positions = vt, buffer, np.asarray(list(positions), dtype=np.intp)
        n_vr = len(variables)
        self.n = n = int(sum(size for _, size in variables))
        self.vr = (ctypes.c_uint * max(n_vr, 1))(*[v.valueReference for v, _ in variables])
        self.name = vt.set if setter else vt.get
        self.call = fn[self.name]
        self._keep = []
        if vt.kind == "bytes":
            self.sizes = (ctypes.c_size_t * max(n, 1))()
            self.values = (vt.ctype * max(n, 1))()
            self.args = (c, self.vr, n_vr, self.sizes, self.values, n)
        else:
            self.values = (vt.ctype * max(n, 1))()
            self.args = calls.values_args(c, self.vr, n_vr, self.values, n)
            self.view = None if vt.kind == "str" else np.ctypeslib.as_array(self.values)[:n]

    def put(self) -> int:
        """Copy the block's values into the C array and call the setter; return the status."""
        vals = self.buffer[self.positions]
        kind = self.vt.kind
        if kind == "str":
            self._keep = [str(x).encode("utf-8") for x in vals]
            for i, b in enumerate(self._keep):
                self.values[i] = b
        elif kind == "bytes":
            data = [bytes(x) for x in vals]
            self._keep = [ctypes.create_string_buffer(x, max(len(x), 1)) for x in data]
            for i, (x, b) in enumerate(zip(data, self._keep)):
                self.sizes[i] = len(x)
                self.values[i] = ctypes.cast(b, self.vt.ctype)
        elif self.vt.name in ("Int64", "UInt64"):
            self.view[:] = np.array([int(x) for x in vals], dtype=self.view.dtype)
        else:
            self.view[:] = vals
        return self.call(*self.args)

    def take(self) -> int:
        """Call the getter and copy the C array into the block's values; return the status."""
        st = self.call(*self.args)
        if st > 1:
            return st
        kind = self.vt.kind
        if kind == "str":
            self.buffer[self.positions] = [(self.values[i] or b"").decode("utf-8", "replace") for i in range(self.n)]
        elif kind == "bytes":
            out = np.empty(self.n, dtype=object)
            out[:] = [ctypes.string_at(self.values[i], self.sizes[i]) if self.sizes[i] else b"" for i in range(self.n)]
            self.buffer[self.positions] = out
        elif self.vt.name in ("Int64", "UInt64"):
            out = np.empty(self.n, dtype=object)
            out[:] = self.view.tolist()
            self.buffer[self.positions] = out
        else:
            self.buffer[self.positions] = self.view
        return st


class _FMUBase(Block):
    """Shared FMU handling: extraction, typed variables, parameters, logging, freeing."""

    def __init__(self, path, name, ports, parameters, rate, interface):
        from fmpy import read_model_description

        self.path = Path(path)
        if not self.path.is_file():
            raise FileNotFoundError(f"FMU file {str(self.path)!r} does not exist")
        md = read_model_description(str(self.path))
        self.model_description = md
        try:
            self.calls: FmiCalls = calls_for(md.fmiVersion)
        except ValueError:
            raise ValueError(f"FMU {str(self.path)!r}: FMI version must be 2.x or 3.x, got {md.fmiVersion}") from None
        self.fmi_version = self.calls.version
        _refuse_clocks(md)
        kind = md.coSimulation if interface == "cs" else md.modelExchange
        if kind is None:
            raise UnsupportedFeature(f"FMU {str(self.path)!r} ({md.modelName}) does not support "
                                     f"{'co-simulation' if interface == 'cs' else 'model exchange'}")
        self._kind = kind
        name = md.modelName if name is None else name
        self.parameters = dict(parameters or {})
        self._variables = {v.name: v for v in md.modelVariables}
        inputs, outputs, in_vars, out_vars, ft = fmu_ports(md, ports, self.parameters)
        super().__init__(name, inputs, outputs, feedthrough=ft, rate=rate)
        self._sizes = variable_sizes(md, self.parameters)
        self.port_variables: dict[str, list[str]] = {}
        self._io_vars = {}
        for ports_, vars_, key in ((inputs, in_vars, "in"), (outputs, out_vars, "out")):
            i, flat = 0, []
            for port in ports_:
                taken, n = [], 0
                while n < port.size:
                    v, size = vars_[i]
                    taken.append((v, size))
                    n += size
                    i += 1
                self.port_variables[port.name] = [v.name for v, _ in taken]
                flat.append((port, taken))
            self._io_vars[key] = flat
        self._param_items = self._check_parameters(self.parameters)
        self.integer_parameters = frozenset(k for k, (vt, *_rest) in self._param_items.items() if vt.kind == "int")
        self.boolean_parameters = frozenset(k for k, (vt, *_rest) in self._param_items.items() if vt.kind == "bool")
        self.can_rollback = bool(kind.canGetAndSetFMUstate)
        self._unzip = None
        self._fmu = None
        self.log: list[tuple[int, str]] = []
        self._instantiated = False
        self._initialized = False
        self._fatal = False
        # the Real / Float64 ports come first (fmu_ports): their values are u[:n_real] and y[:n_real],
        # shared with the ctypes arrays of the one SetReal / GetReal call of every step
        real = {"Real", "Float64"}
        self._n_real = {key: sum(p.size for p, _ in self._io_vars[key] if p.type in real) for key in ("in", "out")}
        self._n_real_in, self._n_real_out = self._n_real["in"], self._n_real["out"]
        self._u_c = (ctypes.c_double * max(self.n_u, 1))()
        self._y_c = (ctypes.c_double * max(self.n_y, 1))()
        self.u = np.ctypeslib.as_array(self._u_c)[: self.n_u]
        self.y = np.ctypeslib.as_array(self._y_c)[: self.n_y]
        self._reset_inputs()
        self._real_vars = {key: [v for p, vs in self._io_vars[key] if p.type in real for v in vs]
                           for key in ("in", "out")}
        self._in_vr_c = (ctypes.c_uint * max(len(self._real_vars["in"]), 1))(
            *[v.valueReference for v, _ in self._real_vars["in"]])
        self._out_vr_c = (ctypes.c_uint * max(len(self._real_vars["out"]), 1))(
            *[v.valueReference for v, _ in self._real_vars["out"]])

    # -- parameters ---------------------------------------------------------------------------
    def _check_parameters(self, values: Mapping) -> dict:
        """``name -> (value type, variable, values, phase)``; each value checked against its variable.

        ``phase`` is when it is set: ``"configuration"`` (FMI 3 structural parameters) or
        ``"instantiated"`` (parameters and start values, before initialisation).
        """
        md, out = self.model_description, {}
        for key, value in values.items():
            v = self._variables.get(key)
            if v is None:
                allowed = sorted(x.name for x in md.modelVariables
                                 if x.causality in ("parameter", "structuralParameter"))
                raise ValueError(f"block {self.name!r}: {key!r} is not a parameter or a state start value of "
                                 f"{md.modelName}; parameters are {allowed}")
            phase = self._settable(v)
            out[key] = self._typed(v, value) + (phase,)
        return out

    def _settable(self, v) -> str:
        """When variable ``v`` may be set before initialisation, or a ValueError naming why it may not."""
        where = f"block {self.name!r}: {v.name!r} (causality {v.causality}, variability {v.variability})"
        if v.type == "Clock":
            raise UnsupportedFeature(f"{where} is a clock; clocks are not supported")
        if v.variability == "constant":
            raise ValueError(f"{where} is a constant and cannot be set")
        if v.causality == "structuralParameter":
            return "configuration"
        if v.causality == "parameter" and v.variability in ("fixed", "tunable"):
            return "instantiated"
        if v.causality in ("local", "output") and v.initial == "exact":
            return "instantiated"  # the start value of a state
        if v.causality == "calculatedParameter":
            raise ValueError(f"{where} is a calculated parameter: the FMU computes it")
        if v.causality == "input":
            raise ValueError(f"{where} is an input: connect it to a signal (its port is {v.name!r})")
        raise ValueError(f"{where} is not a parameter or a state start value; parameters are "
                         f"{sorted(x.name for x in self.model_description.modelVariables if x.causality == 'parameter')}")

    def _typed(self, v, value):
        """``(value type, variable, values)``: ``value`` converted to the variable's type, size checked."""
        vt = self.calls.types.get(v.type)
        where = f"block {self.name!r}: parameter {v.name!r}"
        if vt is None:
            raise UnsupportedFeature(f"{where}: type {v.type} is not supported")
        n = self._sizes[v.name] if hasattr(self, "_sizes") else variable_sizes(self.model_description)[v.name]
        raw = [value] if isinstance(value, (str, bytes, bytearray)) or np.ndim(value) == 0 else list(np.ravel(value))
        if len(raw) != n:
            raise ValueError(f"{where} ({v.type}) has {n} values, got {len(raw)}")
        vals = []
        for x in raw:
            if vt.kind == "int" and (isinstance(x, (bool, np.bool_)) or not float(x).is_integer()
                                     if not isinstance(x, str) else False):
                raise ValueError(f"{where} is an integer, got {x!r}")
            if vt.kind == "bool" and not isinstance(x, (bool, np.bool_)) and x not in (0, 1):
                raise ValueError(f"{where} is a Boolean, got {x!r}")
            if vt.kind == "float" and isinstance(x, (str, bytes)):
                raise ValueError(f"{where} is a number ({v.type}), got {x!r}")
            try:
                c = _coerce(v.name, v.type, int(x) if vt.kind == "int" and not isinstance(x, str) else x)
            except ValueError as exc:
                raise ValueError(f"{where}: {exc}") from None
            vals.append(c if vt.kind != "int" else int(c))
        if vt.kind == "float" and not all(np.isfinite(vals)):
            raise ValueError(f"{where} must be finite, got {value!r}")
        return vt, v, vals

    def _put(self, items) -> None:
        """Set ``(value type, variable, values)`` items, grouped by setter."""
        fn = self._fmu._functions
        by_set: dict[str, list] = {}
        for vt, v, vals, *_ in items:
            by_set.setdefault(vt.set, []).append((vt, v, vals))
        for call, group in by_set.items():
            vt = group[0][0]
            variables = [(v, len(vals)) for _, v, vals in group]
            buffer = np.empty(sum(len(vals) for _, _, vals in group), dtype=object)
            buffer[:] = [x for _, _, vals in group for x in vals]
            ch = _Channel(self.calls, vt, variables, buffer, range(buffer.size), self._c, fn, setter=True)
            self._check(call, ch.put())

    def _set_parameters(self, phase: str = "instantiated"):
        self._put([item for item in self._param_items.values() if item[3] == phase])

    def _configure(self):
        """FMI 3 structural parameters, set in configuration mode."""
        items = [item for item in self._param_items.values() if item[3] == "configuration"]
        if not items:
            return
        fn = self._fmu._functions
        self._check("fmi3EnterConfigurationMode", fn["fmi3EnterConfigurationMode"](self._c))
        self._put(items)
        self._check("fmi3ExitConfigurationMode", fn["fmi3ExitConfigurationMode"](self._c))

    def set_parameters(self, values: Mapping) -> None:
        """Set parameters: before :meth:`setup` any settable one; between steps the tunable ones.

        Raises
        ------
        ValueError
            A variable that is not a parameter, a fixed or structural parameter after
            initialisation, or a value of the wrong type or size; the message names the variable.
        """
        if not self._initialized:
            items = self._check_parameters(values)
            if any(item[3] == "configuration" for item in items.values()):
                bad = [k for k, item in items.items() if item[3] == "configuration"
                       and self._sizes[k] != variable_sizes(self.model_description, {**self.parameters,
                                                                                    **values})[k]]
                if bad:
                    raise ValueError(f"block {self.name!r}: structural parameters {bad} size the ports; give them "
                                     "when the block is made")
            self.parameters.update(values)
            self._param_items.update(items)
            return
        items = []
        for key, value in values.items():
            v = self._variables.get(key)
            if v is None or v.causality not in ("parameter", "structuralParameter") or v.variability != "tunable" \
                    or v.causality == "structuralParameter":
                what = "no variable" if v is None else f"causality {v.causality}, variability {v.variability}"
                raise ValueError(f"block {self.name!r}: {key!r} ({what}) cannot be set after initialisation; only "
                                 "tunable parameters (causality parameter, variability tunable) can")
            items.append(self._typed(v, value))
        self._apply_tunable(items)
        self.parameters.update(values)

    def _apply_tunable(self, items) -> None:
        self._put(items)

    # -- inputs and outputs -------------------------------------------------------------------
    def _bind_io(self):
        """Bind the per-step input and output calls once: one SetReal / GetReal call on ``u`` / ``y``
        for the Real ports, one channel per other type."""
        fn, calls = self._fmu._functions, self.calls
        real = calls.types["Real" if calls.version == 2 else "Float64"]
        self._set, self._get = fn[real.set], fn[real.get]
        self._set_name, self._get_name = real.set, real.get
        n_in, n_out = self._n_real["in"], self._n_real["out"]
        self._set_args = calls.values_args(self._c, self._in_vr_c, len(self._real_vars["in"]), self._u_c, n_in)
        self._get_args = calls.values_args(self._c, self._out_vr_c, len(self._real_vars["out"]), self._y_c, n_out)
        self._in_channels = self._channels("in", fn, setter=True)
        self._out_channels = self._channels("out", fn, setter=False)

    def _channels(self, key, fn, setter):
        return [_Channel(self.calls, vt, members, buf, positions, self._c, fn, setter)
                for vt, buf, members, positions in self._channel_groups(key)]

    def _channel_groups(self, key):
        """``(value type, buffer, variables, positions)`` per setter (getter) of the ports that are not Real."""
        groups: dict[str, tuple] = {}
        slices = self.in_slices if key == "in" else self.out_slices
        for port, members in self._io_vars[key]:
            if port.type in ("Real", "Float64"):
                continue
            vt = self.calls.types[port.type]
            buf = (self.in_buffer if key == "in" else self.out_buffer)(port.name)
            # FMI 3 Enumerations share fmi3SetInt64 with Int64 ports, but not their buffer
            entry = groups.setdefault((vt.set, port.is_object), (vt, buf, [], []))
            entry[2].extend(members)
            entry[3].extend(range(slices[port.name].start, slices[port.name].stop))
        return list(groups.values())

    def _set_inputs(self):
        if self._n_real_in:
            st = self._set(*self._set_args)
            if st > 1:
                self._check(self._set_name, st)
        if self._in_channels:
            for ch in self._in_channels:
                st = ch.put()
                if st > 1:
                    self._check(ch.name, st)

    def _get_outputs(self):
        if self._n_real_out:
            st = self._get(*self._get_args)
            if st > 1:
                self._check(self._get_name, st)
        if self._out_channels:
            for ch in self._out_channels:
                st = ch.take()
                if st > 1:
                    self._check(ch.name, st)

    def evaluate(self, t):
        self._set_inputs()
        self._get_outputs()

    # -- logging, life cycle ------------------------------------------------------------------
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

    def _instantiate(self, fmu, **options):
        """Instantiate with a logger that keeps the FMU's messages in :attr:`log` (quoted in errors).

        FMI 2 messages are kept as the FMU passes them: printf-style arguments are not expanded.
        """
        self.log = []
        _INSTANTIATE[self.fmi_version](self, fmu, **options)
        self._instantiated = True
        self._c = fmu.component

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


def _instantiate_fmi2(block, fmu, **options):
    from fmpy import calloc, free
    from fmpy.fmi2 import (fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE, fmi2CallbackFunctions,
                           fmi2CallbackLoggerTYPE)

    cb = fmi2CallbackFunctions()
    cb.logger = fmi2CallbackLoggerTYPE(lambda env, instance, status, category, message:
                                       block._record_log(status, category, message))
    cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
    cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
    # fmpy.logging.addLoggerProxy is not used on purpose: it stores the callback in one
    # process-wide C variable, which would outlive this block (and crash later loggers)
    block._callbacks = cb
    fmu.instantiate(callbacks=cb)


def _instantiate_fmi3(block, fmu, **options):
    fmu.instantiate(logMessage=lambda env, status, category, message: block._record_log(status, category, message),
                    **options)


_STATUS = (Status.OK, Status.WARNING)

#: fmpy's instantiate of each version: the FMI 2 logger travels in a callback struct, FMI 3's alone
_INSTANTIATE = {2: _instantiate_fmi2, 3: _instantiate_fmi3}


class FMUBlock(_FMUBase):
    """An FMI 2.0 or 3.0 co-simulation FMU.

    Parameters
    ----------
    path : path-like
        The ``.fmu`` file.
    name : str, optional
        Block name (default: the model name).
    ports : mapping of str to list of str, optional
        Vector ports grouped from scalar variables of one type (see :func:`fmu_ports`).
    parameters : mapping of str to value, optional
        Values of parameters (any type: numbers, Booleans, strings, bytes, arrays), of FMI 3
        structural parameters (set in configuration mode; they may size array ports) and start
        values of states (``initial="exact"``), set before initialisation. Tunable parameters
        can be changed between steps with :meth:`set_parameters`.
    rate : int
        Multiple of the base step.
    event_mode : bool
        FMI 3: handle the FMU's events in event mode (``eventModeUsed``) when ``doStep`` reports
        ``eventHandlingNeeded``; needs ``hasEventMode``.
    early_return : bool
        FMI 3: let ``doStep`` return early at an internal event (``earlyReturnAllowed``); the block
        handles the event and completes its step from ``lastSuccessfulTime``. Needs
        ``canReturnEarlyAfterIntermediateUpdate``.
    intermediate_update : callable, optional
        FMI 3: ``intermediate_update(time, can_return_early) -> bool``, called by the FMU
        inside ``doStep`` (``providesIntermediateUpdate``); True asks for an early return.

    Notes
    -----
    fmpy loads the FMU and makes the life-cycle calls; a step (set every input, ``doStep``, get
    every output) is one call of the runtime's native entry ``cosim_fmu_step``
    (:mod:`cosim.runtime.native`) on value arrays bound at setup, and the compiled run loop makes
    that call with no Python in between (:meth:`native_kernel`). String, Binary and 64-bit integer
    ports are set and read by Python channels around it.

    The direct feedthrough is read from ``ModelStructure/Outputs`` (an output without a
    ``dependencies`` attribute depends on every input). Rollback is available when the FMU
    declares ``canGetAndSetFMUstate``. Every FMI status above Warning raises
    :class:`FMUCallError`, except the DISCARD / ERROR / FATAL of ``DoStep``, which
    :meth:`step` returns to the master. An FMU's request to end the simulation (FMI 2:
    ``fmi2Discard`` with ``fmi2Terminated``; FMI 3: ``terminateSimulation``) is returned as
    :attr:`Status.TERMINATED`, with :attr:`terminated_at` (s) and :attr:`terminate_reason`.
    """

    def __init__(self, path, name: str | None = None, *, ports: Mapping[str, Sequence[str]] | None = None,
                 parameters: Mapping | None = None, rate: int = 1, event_mode: bool = False,
                 early_return: bool = False, intermediate_update: Callable | None = None):
        super().__init__(path, name, ports, parameters, rate, "cs")
        cs = self._kind
        for flag, wanted, needs in (("event_mode", event_mode, "hasEventMode"),
                                    ("early_return", early_return, "canReturnEarlyAfterIntermediateUpdate"),
                                    ("intermediate_update", intermediate_update is not None,
                                     "providesIntermediateUpdate")):
            if wanted and (self.fmi_version != 3 or not getattr(cs, needs, False)):
                raise UnsupportedFeature(f"block {self.name!r}: {flag} needs an FMI 3 FMU that declares {needs}; "
                                         f"{self.model_description.modelName} (FMI {self.model_description.fmiVersion})"
                                         " does not")
        if intermediate_update is not None and not callable(intermediate_update):
            raise ValueError(f"block {self.name!r}: intermediate_update must be callable, got {intermediate_update!r}")
        self.event_mode, self.early_return = bool(event_mode), bool(early_return)
        self.intermediate_update = intermediate_update
        self._state = ctypes.c_void_p()
        self._n = None  # the native struct (cosim_fmu), made at setup
        self._may_roll_back = False
        self._obj_in = self._obj_out = ()
        self._objects = False
        self.terminated_at: float | None = None
        self.terminate_reason = ""
        #: FMI 3 events handled in event mode, and early returns, in the last run
        self.events = 0
        self.early_returns = 0

    def setup(self, t0, h, n_steps):
        from fmpy.fmi2 import FMU2Slave
        from fmpy.fmi3 import FMU3Slave

        self._reset_inputs()
        self.terminated_at, self.terminate_reason, self.events, self.early_returns = None, "", 0, 0
        fmu = self._open({2: FMU2Slave, 3: FMU3Slave}[self.fmi_version])
        fn = fmu._functions
        options = {}
        if self.fmi_version == 3:
            options = dict(eventModeUsed=self.event_mode, earlyReturnAllowed=self.early_return)
            if self.intermediate_update is not None:
                options["intermediateUpdate"] = self._on_intermediate_update
        self._instantiate(fmu, **options)
        self._state = ctypes.c_void_p()
        self._bind_io()
        self._configure()
        self._set_parameters()
        self.calls.enter_initialization(fn, self._check, self._c, t0)
        self._initialized = True
        self._set_inputs()
        call = self.calls.name("ExitInitializationMode")
        self._check(call, fn[call](self._c))
        if self.event_mode:
            # FMI 3 with event mode: the FMU starts in event mode after initialisation
            if self._update_discrete_states(t0):
                raise FMUCallError(self.name, "fmi3UpdateDiscreteStates", Status.ERROR,
                                   "the FMU asked to terminate during initialisation")
            self._check("fmi3EnterStepMode", fn["fmi3EnterStepMode"](self._c))
        self._get_outputs()

    # -- the native step: set inputs, doStep, get outputs in one call ----------------------------------
    @property
    def may_roll_back(self) -> bool:
        return self._may_roll_back

    @may_roll_back.setter
    def may_roll_back(self, value: bool) -> None:
        # the native struct carries FMI's noSetFMUStatePriorToCurrentPoint, so it follows the flag
        self._may_roll_back = bool(value)
        if self._n is not None:
            self._n.no_prior = not self._may_roll_back

    def _bind_io(self):
        """Bind the per-step calls once: every numeric port in one native struct (``cosim_fmu`` of
        :mod:`cosim.runtime.native`), the String, Binary and 64-bit integer ports in Python channels."""
        from cosim.runtime import native

        ffi, lib = native.library()
        fn, calls = self._fmu._functions, self.calls
        real = calls.types["Real" if calls.version == 2 else "Float64"]
        keep, names = [], []
        codes = _ctype_codes(lib)

        def address(name):
            return ffi.cast("void *", ctypes.cast(fn[name], ctypes.c_void_p).value)

        def channels(key, buffer):
            rows, python = [], []
            n_real = self._n_real[key]
            if n_real:
                vars_ = self._real_vars[key]
                vr = np.array([v.valueReference for v, _ in vars_], dtype=np.uint32)
                keep.append(vr)
                rows.append(dict(ctype=codes[real.ctype, real.kind], call=address(real.set if key == "in" else real.get),
                                 vr=native.pointer(vr, ctype="unsigned int *"), n_vr=len(vars_), n=n_real,
                                 pos=ffi.NULL, values=native.pointer(buffer)))
                names.append(real.set if key == "in" else real.get)
            for vt, buf, members, positions in self._channel_groups(key):
                if buf is not buffer:  # an object-valued port: a Python channel
                    python.append(_Channel(calls, vt, members, buf, positions, self._c, fn, key == "in"))
                    continue
                vr = np.array([v.valueReference for v, _ in members], dtype=np.uint32)
                pos = np.array(positions, dtype=np.int_)
                values = np.zeros(max(len(positions), 1), dtype=np.dtype(vt.ctype))
                keep.extend((vr, pos, values))
                name = vt.set if key == "in" else vt.get
                rows.append(dict(ctype=codes[vt.ctype, vt.kind], call=address(name),
                                 vr=native.pointer(vr, ctype="unsigned int *"), n_vr=len(members), n=len(positions),
                                 pos=native.pointer(pos, ctype="long *"), values=ffi.cast("void *", values.ctypes.data)))
                names.append(name)
            table = ffi.new("cosim_channel[]", max(len(rows), 1))
            for i, row in enumerate(rows):
                for attr, value in row.items():
                    setattr(table[i], attr, value)
            keep.append(table)
            return table, len(rows), python

        ins, n_in, self._obj_in = channels("in", self.u)
        outs, n_out, self._obj_out = channels("out", self.y)
        self._n = ffi.new("cosim_fmu *", {
            "version": calls.version, "instance": ffi.cast("void *", self._c), "do_step": address(calls.name("DoStep")),
            "no_prior": not self.may_roll_back, "u": native.pointer(self.u), "y": native.pointer(self.y),
            "n_in": n_in, "n_out": n_out, "in": ins, "out": outs})
        self._native_keep, self._native_names = keep, names
        self._objects = bool(self._obj_in or self._obj_out)
        self._nset, self._nget, self._neval = lib.cosim_fmu_set, lib.cosim_fmu_get, lib.cosim_fmu_evaluate
        self._nstep, self._ndo = lib.cosim_fmu_step, lib.cosim_fmu_do_step
        self._codes = (lib.COSIM_FMU_CALL_FAILED, lib.COSIM_FMU_STEP_UNUSUAL)

    def _native_failed(self):
        """Raise the FMUCallError of the setter or getter that failed in the native struct."""
        self._check(self._native_names[self._n.failed], self._n.failed_status)
        raise RuntimeError(f"block {self.name!r}: the native FMU call reported a failure it did not record")

    def _set_inputs(self):
        if self._nset(self._n):
            self._native_failed()
        for ch in self._obj_in:
            st = ch.put()
            if st > 1:
                self._check(ch.name, st)

    def _get_outputs(self):
        if self._nget(self._n):
            self._native_failed()
        for ch in self._obj_out:
            st = ch.take()
            if st > 1:
                self._check(ch.name, st)

    def evaluate(self, t):
        for ch in self._obj_in:
            st = ch.put()
            if st > 1:
                self._check(ch.name, st)
        if self._neval(self._n, t):
            self._native_failed()
        for ch in self._obj_out:
            st = ch.take()
            if st > 1:
                self._check(ch.name, st)

    def native_kernel(self):
        """The native ``cosim_fmu`` struct and its entry points, for the compiled run loop; None for an FMU with
        String, Binary or 64-bit integer ports (those go through Python channels)."""
        if self._n is None or self._obj_in or self._obj_out:
            return None
        from cosim.runtime.native import NativeKernel, library

        _, lib = library()
        return NativeKernel(self._n, evaluate=lib.cosim_fmu_evaluate, step=lib.cosim_fmu_step,
                            finish=self._native_finish, keep=(self._native_keep,))

    def _native_finish(self, phase, code, t, h):
        if code == self._codes[0]:
            self._native_failed()
        if phase == "step" and code == self._codes[1]:
            return self._unusual_step(t, h, self._n.step_status)
        raise RuntimeError(f"block {self.name!r}: unexpected native code {code} in {phase} at t = {t:.6g} s")

    def _on_intermediate_update(self, env, time, set_requested, get_allowed, step_finished, can_return_early,
                                early_return_requested, early_return_time):
        try:
            ask = bool(self.intermediate_update(float(time), bool(can_return_early)))
        except Exception as exc:  # an exception cannot cross the C callback: log it and go on
            self._record_log(Status.ERROR, b"intermediateUpdate", f"intermediate_update raised {exc!r}")
            ask = False
        early_return_requested[0] = ask and bool(can_return_early)
        early_return_time[0] = float(time)

    def _update_discrete_states(self, t) -> bool:
        """Event iteration until the discrete states are stable; True when the FMU asks to terminate."""
        fn = self._fmu._functions
        for _ in range(1000):
            update = self.calls.update_discrete_states(fn, self._check, self._c)
            if update.terminate:
                return True
            if not update.again:
                return False
        raise FMUCallError(self.name, self.calls.update_discrete, Status.ERROR,
                           f"the discrete states did not settle after 1000 event iterations at t = {t:.6g} s")

    def step(self, t, h):
        if self._objects:
            return self._step_with_objects(t, h)
        code = self._nstep(self._n, t, h)  # the hot path: one native call, then a table look-up
        return _STATUS[code] if code < 2 else self._native_finish("step", code, t, h)

    def _step_with_objects(self, t, h):
        for ch in self._obj_in:
            st = ch.put()
            if st > 1:
                self._check(ch.name, st)
        code = self._nstep(self._n, t, h)
        if code > 1:
            return self._native_finish("step", code, t, h)
        for ch in self._obj_out:
            st = ch.take()
            if st > 1:
                self._check(ch.name, st)
        return _STATUS[code]

    def _unusual_step(self, t, h, st):
        """A doStep that did not just succeed: FMI 3 flags, a terminate request, Discard, Error, Fatal."""
        if self.fmi_version == 3 and st <= 1:
            st = self._after_fmi3_step(t, h, st)
        elif st == Status.DISCARD and self.fmi_version == 2 and self._fmi2_terminated():
            self._get_outputs()  # the values at the last successful time
            return Status.TERMINATED
        if st >= Status.FATAL and st != Status.TERMINATED:
            self._fatal = True
        if st > 1 and st != Status.TERMINATED:
            return Status(st) if st in range(5) else Status.ERROR
        self._get_outputs()
        return Status(st)

    def _after_fmi3_step(self, t, h, st) -> int:
        """FMI 3 doStep flags: events in event mode, early returns completed, terminate requests."""
        fn = self._fmu._functions
        n = self._n
        end = t + h
        while True:
            event, terminate, early = bool(n.event), bool(n.terminate), bool(n.early)
            if terminate:
                self.terminated_at, self.terminate_reason = float(n.last), "terminateSimulation"
                return Status.TERMINATED
            t_now = float(n.last) if early else end
            if event and self.event_mode:
                self.events += 1
                self._check("fmi3EnterEventMode", fn["fmi3EnterEventMode"](self._c))
                if self._update_discrete_states(t_now):
                    self.terminated_at, self.terminate_reason = t_now, "terminateSimulation (event update)"
                    return Status.TERMINATED
                self._check("fmi3EnterStepMode", fn["fmi3EnterStepMode"](self._c))
            if not early or end - t_now <= 1e-12 * max(1.0, abs(end)):
                return st
            # an early return: go on from where the FMU stopped to the end of this block step
            self.early_returns += 1
            st = self._ndo(n, t_now, end - t_now)
            if st > 1:
                return st

    def _fmi2_terminated(self) -> bool:
        """After fmi2Discard: did the FMU terminate (fmi2Terminated), and when (fmi2LastSuccessfulTime)?"""
        from fmpy.fmi2 import fmi2LastSuccessfulTime, fmi2Terminated

        fn = self._fmu._functions
        flag, last = ctypes.c_int(), ctypes.c_double()
        if fn["fmi2GetBooleanStatus"](self._c, fmi2Terminated, ctypes.byref(flag)) > 1 or not flag.value:
            return False
        if fn["fmi2GetRealStatus"](self._c, fmi2LastSuccessfulTime, ctypes.byref(last)) <= 1:
            self.terminated_at = float(last.value)
        self.terminate_reason = "fmi2Discard with fmi2Terminated"
        return True

    def save(self):
        if not self.can_rollback:
            super().save()
        call = self.calls.get_state
        self._check(call, self._fmu._functions[call](self._c, ctypes.byref(self._state)))

    def restore(self):
        if not self.can_rollback:
            super().restore()
        call = self.calls.set_state
        self._check(call, self._fmu._functions[call](self._c, self._state))
        self._get_outputs()

    def close(self):
        if self._fmu is not None and self._state.value and not self._fatal:
            try:
                self._fmu._functions[self.calls.free_state](self._c, ctypes.byref(self._state))
            except Exception:
                pass
        self._state = ctypes.c_void_p()
        self._n = None  # the instance goes: nothing may call into it through the native struct
        self._obj_in = self._obj_out = ()
        self._objects = False
        super().close()


def _ctype_codes(lib) -> dict:
    """The native value type (``COSIM_F64`` ... of ``native.h``) of each (ctypes type, kind) of the call tables."""
    return {(ctypes.c_double, "float"): lib.COSIM_F64, (ctypes.c_float, "float"): lib.COSIM_F32,
            (ctypes.c_int8, "int"): lib.COSIM_I8, (ctypes.c_uint8, "int"): lib.COSIM_U8,
            (ctypes.c_int16, "int"): lib.COSIM_I16, (ctypes.c_uint16, "int"): lib.COSIM_U16,
            (ctypes.c_int32, "int"): lib.COSIM_I32, (ctypes.c_uint32, "int"): lib.COSIM_U32,
            (ctypes.c_int64, "int"): lib.COSIM_I64, (ctypes.c_int, "bool"): lib.COSIM_BOOL_INT,
            (ctypes.c_bool, "bool"): lib.COSIM_BOOL}
