"""Co-simulation FMU blocks: FMI 2.0 / 3.0 through fmpy's low-level calls, ports read from the model description."""

from __future__ import annotations

import ctypes
import shutil
import tempfile
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from cosim.runtime.blocks.base import Block, FMUCallError, Port, Status
from cosim.runtime.blocks.fmi_calls import FmiCalls, calls_for

__all__ = ["FMUBlock", "fmu_ports"]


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
    """Shared FMU handling: extraction, variables, parameters, logging, freeing."""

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
        by_type: dict[str, list] = {}
        cast = {"float": float, "int": int, "bool": bool}
        for k, v in self.parameters.items():
            vt = self.calls.types.get(variables[k].type)
            if vt is None or vt.kind not in cast or vt.name not in ("Real", "Float64", "Integer", "Int32",
                                                                    "Enumeration", "Boolean"):
                raise ValueError(f"block {name!r}: parameter {k!r} has type {variables[k].type}, which this block "
                                 "cannot set (Real/Float64, Integer/Int32 and Boolean are supported)")
            if vt.kind == "int" and (isinstance(v, bool) or int(v) != v):
                raise ValueError(f"block {name!r}: parameter {k!r} is an integer, got {v!r}")
            if vt.kind == "bool" and not isinstance(v, (bool, np.bool_)) and v not in (0, 1):
                raise ValueError(f"block {name!r}: parameter {k!r} is a Boolean, got {v!r}")
            by_type.setdefault(vt.set, (vt, []))[1].append((variables[k].valueReference, cast[vt.kind](v)))
        self._param_sets = list(by_type.values())
        self.integer_parameters = frozenset(k for k in self.parameters
                                            if self.calls.types[variables[k].type].kind == "int")
        self.boolean_parameters = frozenset(k for k in self.parameters
                                            if self.calls.types[variables[k].type].kind == "bool")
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
        for vt, items in self._param_sets:
            n = len(items)
            vr = (ctypes.c_uint * n)(*[r for r, _ in items])
            val = (vt.ctype * n)(*[x for _, x in items])
            self._check(vt.set, fn[vt.set](*self.calls.values_args(self._c, vr, n, val)))

    def _bind_io(self):
        """Pre-build the argument tuples of the per-step input and output calls (no allocation per step)."""
        fn, calls = self._fmu._functions, self.calls
        real = calls.types["Real" if calls.version == 2 else "Float64"]
        self._set, self._get = fn[real.set], fn[real.get]
        self._set_name, self._get_name = real.set, real.get
        self._set_args = calls.values_args(self._c, self._in_vr_c, self.n_u, self._u_c)
        self._get_args = calls.values_args(self._c, self._out_vr_c, self.n_y, self._y_c)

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
        fmu = self._open({2: FMU2Slave, 3: FMU3Slave}[self.fmi_version])
        fn = fmu._functions
        self._instantiate(fmu)
        self._state = ctypes.c_void_p()
        self._bind_io()
        self._do = fn[self.calls.name("DoStep")]
        # FMI 3's doStep also reports eventHandlingNeeded, terminateSimulation, earlyReturn and
        # lastSuccessfulTime through pointers, bound once here
        self._flags = [ctypes.c_bool() for _ in range(self.calls.step_flags)]
        self._last = ctypes.c_double()
        self._step_out = tuple(ctypes.byref(f) for f in self._flags) + \
            ((ctypes.byref(self._last),) if self._flags else ())
        self._terminate_flag = self._flags[1:2]
        self._set_parameters()
        self.calls.enter_initialization(fn, self._check, self._c, t0)
        self._initialized = True
        self._set_inputs()
        call = self.calls.name("ExitInitializationMode")
        self._check(call, fn[call](self._c))
        self._get_outputs()

    def step(self, t, h):
        self._set_inputs()
        st = self._do(self._c, t, h, not self.may_roll_back, *self._step_out)
        for flag in self._terminate_flag:
            if st <= 1 and flag.value:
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
        super().close()
