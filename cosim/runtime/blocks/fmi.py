"""Co-simulation FMU blocks: FMI 2.0 / 3.0 through fmpy's low-level calls, ports read from the model description."""

from __future__ import annotations

import ctypes
import shutil
import tempfile
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from cosim.runtime.blocks.base import Block, FMUCallError, Port, Status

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
