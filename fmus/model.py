"""The model-description entry point: any CasADi model as states, inputs, parameters, outputs, equations and events.

A :class:`FmuModel` is everything the build needs to know about a model, independent of FMI:

- continuous time: ``xdot = f(x, u, p)``, ``y = g(x, u, p)``;
- discrete time (``sample_period`` set): at every sample instant ``t_k = t_start + k*Ts``,
  ``y(k) = g(x(k), u(k), p)`` and ``x(k+1) = f(x(k), u(k), p)``, computed inside ``doStep`` from the
  inputs at the step's start; the outputs hold ``y(k)`` until the next sample (no direct
  feedthrough). ``feedback`` pairs an output with an input that it predicts: with the Integer
  parameter ``free_run = 1`` the FMU feeds ``y(k)`` back in place of that input (a NARX network
  in free run);
- state events (continuous time, ``indicator`` set): event indicators ``z = indicator(x, u, p)``;
  ``f``, ``g`` and ``valid`` then take a fourth input ``m``, the *modes*: ``m_i = 1`` while
  ``z_i > 0`` held at the last event, else ``0``. Between events ``m`` is frozen, so the right-hand
  side is smooth; at an event (a zero crossing of some ``z_i``, located by the importer in Model
  Exchange and by ``doStep`` itself in Co-Simulation) the *event iteration* runs::

      repeat: m := [z(x, u, p) > 0];  x := reset(x, u, p, m)   until neither changes

  (:func:`fmus.reference.event_iteration`; ``reset`` must reach a fixed point, e.g. a bounce
  ``v := -e v`` applied only while ``v < 0``);
- an optional validity hook ``margin = valid(x, u, p)``: the model is valid iff every margin is
  ``>= 0``; a negative margin is an FMI error whose log line names the margin, its value and the
  variables it depends on (e.g. the 6-PGK workspace test ``b^2 - c >= 0`` per leg, eq. (1)).

Ranges: every state, input and parameter carries ``min``/``max``; setting a value outside, or a
NaN/inf, is an FMI error that names the variable and the value.

An example (a damped pendulum) is in :class:`FmuModel`, a bouncing ball in :func:`fmus.reference.event_iteration`;
:func:`fmus.build.build_fmu` turns a model into an FMU.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from fmus.variables import Signal, Variable, VariableTable
from symbolic.units import derivative_unit

__all__ = ["FmuModel", "SolverDefaults", "ModelStructure", "SAMPLE_PERIOD_RANGE", "MAX_SAMPLES_LIMIT",
           "MAX_EVENTS_PER_STEP", "MAX_EVENT_ITERATIONS"]

_SOLVERS = {"rk4": 1, "dopri5": 2}

SAMPLE_PERIOD_RANGE = (1e-9, 1e9)
"""Admissible sample periods [s] of a discrete-time model (checked at build and again at instantiation)."""

MAX_SAMPLES_LIMIT = 100_000_000
"""Upper bound of the tunable per-doStep sample budget ``max_samples`` of a discrete-time FMU."""

MAX_EVENTS_PER_STEP = 1_000
"""State events one Co-Simulation ``doStep`` handles; one more is a Discard at the last event (Zeno, chattering)."""

MAX_EVENT_ITERATIONS = 100
"""Rounds of the event iteration before it is an error (a ``reset`` without a fixed point)."""

_RESERVED = {"time", "solver", "n_substeps", "rel_tol", "abs_tol", "max_steps", "max_samples", "free_run"}
@dataclass(frozen=True)
class SolverDefaults:
    """Start values of the doStep solver parameters (all tunable FMU parameters).

    Parameters
    ----------
    method : {"rk4", "dopri5"}
        Fixed-step RK4, or the error-controlled Dormand-Prince 5(4).
    n_substeps : int
        RK4 sub-steps per communication step (1..100000).
    rel_tol, abs_tol : float
        DOPRI5 tolerances.
    max_steps : int
        DOPRI5 step budget per communication step; exceeding it is fmi2Discard.
    """

    method: str = "rk4"
    n_substeps: int = 1
    rel_tol: float = 1e-8
    abs_tol: float = 1e-10
    max_steps: int = 100000

    def __post_init__(self):
        if self.method not in _SOLVERS:
            raise ValueError(f"solver method must be one of {sorted(_SOLVERS)}, got {self.method!r}")
        if not (isinstance(self.n_substeps, int) and 1 <= self.n_substeps <= 100000):
            raise ValueError(f"n_substeps must be an int in [1, 100000], got {self.n_substeps!r}")
        if not (isinstance(self.max_steps, int) and 1 <= self.max_steps <= 100000000):
            raise ValueError(f"max_steps must be an int in [1, 1e8], got {self.max_steps!r}")
        for name in ("rel_tol", "abs_tol"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and 0 < v < 1):
                raise ValueError(f"{name} must be in (0, 1), got {v!r}")


@dataclass(frozen=True)
class ModelStructure:
    """Dependencies (value references) of the FMI ModelStructure, computed from CasADi sparsity.

    Attributes
    ----------
    outputs : dict
        output vr -> vrs of the states and inputs it depends on (direct feedthrough = an input in it);
        empty for the held outputs of a discrete-time model.
    derivatives : dict
        derivative vr -> vrs of the states and inputs it depends on.
    initial_unknowns : dict
        calculated vr -> vrs of the states, inputs and parameters it depends on at initialization.
    event_indicators : dict
        event-indicator vr -> vrs of the states and inputs it depends on.
    """

    outputs: dict
    derivatives: dict
    initial_unknowns: dict
    event_indicators: dict = field(default_factory=dict)


@dataclass(frozen=True)
class FmuModel:
    """A CasADi model ready to become an FMU (see the module docstring).

    Parameters
    ----------
    name : str
        Model name and FMI ``modelIdentifier`` (a C identifier), e.g. ``"PGK6_Plant"``.
    g : casadi.Function
        ``(x[nx], u[nu], p[np]) -> (y[ny])``; ``(x, u, p, m[nz]) -> y`` for a model with events.
    f : casadi.Function or None
        ``(x, u, p) -> (xdot[nx])`` (or ``x[k+1]`` when ``sample_period`` is set; ``(x, u, p, m)`` with
        events); ``None`` when ``nx = 0``.
    states, inputs, parameters, outputs : tuple of Signal
        One :class:`~fmus.variables.Signal` per scalar of x, u, p and y, in vector order. The ``start`` of an
        output is the value a discrete-time model holds before its first sample.
    state_outputs : tuple of str
        States also exposed as FMU outputs (causality ``output``, initial ``exact``).
    fixed_parameters : tuple of str
        Parameters that may only be set before initialization; the others are tunable.
    valid : casadi.Function or None
        ``(x, u, p) -> (margin[nv])`` (``(x, u, p, m)`` with events); valid iff all margins ``>= 0``.
    valid_labels : tuple of str
        One label per margin for the error message (e.g. ``"leg 3 b^2 - c"``).
    valid_message : str
        What a violation means, e.g. ``"pose outside the workspace"``.
    sample_period : float or None
        ``None`` for a continuous-time model, else ``Ts`` [s] of the discrete-time model, in
        :data:`SAMPLE_PERIOD_RANGE`.
    solver : SolverDefaults
        Start values of the doStep solver parameters (continuous models with states).
    description : str
        One line for ``modelDescription.xml``.
    default_experiment : tuple
        ``(start_time, stop_time, step_size)`` [s] of the ``DefaultExperiment`` and the golden run.
    indicator : casadi.Function or None
        ``(x, u, p) -> (z[nz])``: the event indicators of a continuous-time model (module docstring).
    event_indicators : tuple of Signal
        One Signal (name, unit, description) per indicator: the FMU variables that hold them.
    reset : casadi.Function or None
        ``(x, u, p, m) -> (x_plus[nx])`` applied in the event iteration; ``None`` keeps the states.
    feedback : tuple of (str, str)
        Discrete-time models: ``(output, input)`` pairs; with ``free_run = 1`` the output of a sample
        replaces the input in that sample's state update.
    max_samples : int
        Discrete-time models: start value of the tunable per-doStep sample budget ``max_samples``.
    notes : tuple of str
        Paragraphs of model-specific semantics for ``documentation/index.html``.

    Examples
    --------
    A damped, driven pendulum, ``phi'' = -g/l sin(phi) - d phi' + torque``, with its energy as output:

    >>> import casadi as ca
    >>> from fmus import FmuModel, Signal
    >>> x, u, p = ca.SX.sym("x", 2), ca.SX.sym("u", 1), ca.SX.sym("p", 2)
    >>> xdot = ca.vertcat(x[1], -p[0] * ca.sin(x[0]) - p[1] * x[1] + u[0])
    >>> model = FmuModel(
    ...     name="Pendulum",
    ...     f=ca.Function("f", [x, u, p], [xdot]),
    ...     g=ca.Function("g", [x, u, p], [p[0] * (1 - ca.cos(x[0])) + 0.5 * x[1] ** 2]),
    ...     states=(Signal("phi", "rad", start=0.5), Signal("omega", "rad/s")),
    ...     inputs=(Signal("torque", "rad/s2", min=-10, max=10),),
    ...     parameters=(Signal("g_over_l", "1/s2", start=9.81, min=0, max=100),
    ...                 Signal("damping", "1/s", start=0.1, min=0)),
    ...     outputs=(Signal("energy", "J"),),
    ...     state_outputs=("phi", "omega"),
    ... )
    >>> model.sizes, model.has_model_exchange
    ((2, 1, 2, 1), True)
    >>> table = model.variable_table()
    >>> deps = model.structure().derivatives          # der(omega) feels the torque; der(phi) only omega
    >>> {table.variables[vr].name: [table.variables[d].name for d in ds] for vr, ds in deps.items()}
    {'der(phi)': ['omega'], 'der(omega)': ['phi', 'omega', 'torque']}
    >>> FmuModel(name="Pendulum", g=model.g, states=model.states, inputs=model.inputs,
    ...          parameters=model.parameters, outputs=model.outputs)
    Traceback (most recent call last):
    ...
    ValueError: Pendulum: f is required when the model has 2 states
    """

    name: str
    g: ca.Function
    f: ca.Function | None = None
    states: tuple = ()
    inputs: tuple = ()
    parameters: tuple = ()
    outputs: tuple = ()
    state_outputs: tuple = ()
    fixed_parameters: tuple = ()
    valid: ca.Function | None = None
    valid_labels: tuple = ()
    valid_message: str = "outside the valid domain"
    sample_period: float | None = None
    solver: SolverDefaults = field(default_factory=SolverDefaults)
    description: str = ""
    default_experiment: tuple = (0.0, 1.0, 1e-3)
    indicator: ca.Function | None = None
    event_indicators: tuple = ()
    reset: ca.Function | None = None
    feedback: tuple = ()
    max_samples: int = 10_000
    notes: tuple = ()

    def __post_init__(self):
        if not isinstance(self.name, str) or not self.name.isidentifier() or not self.name.isascii():
            raise ValueError(f"model name must be an ASCII C identifier, got {self.name!r}")
        for label in ("states", "inputs", "parameters", "outputs", "event_indicators"):
            group = getattr(self, label)
            if not isinstance(group, tuple) or not all(isinstance(s, Signal) for s in group):
                raise ValueError(f"{self.name}: {label} must be a tuple of Signal, got {group!r}")
        nx, nu, n_p, ny = self.sizes
        if ny == 0:
            raise ValueError(f"{self.name}: a model needs at least one output Signal, got outputs=()")
        self._check_events()
        self._check_function("g", self.g, ny, self.n_events)
        if nx > 0 and self.f is None:
            raise ValueError(f"{self.name}: f is required when the model has {nx} states")
        if self.f is not None:
            self._check_function("f", self.f, nx, self.n_events)
        state_names = {s.name for s in self.states}
        for s in self.state_outputs:
            if s not in state_names:
                raise ValueError(f"{self.name}: state_outputs entry {s!r} is not a state; states are {sorted(state_names)}")
        par_names = {s.name for s in self.parameters}
        for s in self.fixed_parameters:
            if s not in par_names:
                raise ValueError(f"{self.name}: fixed_parameters entry {s!r} is not a parameter; "
                                 f"parameters are {sorted(par_names)}")
        if self.valid is not None:
            nv = self.valid.size1_out(0) * self.valid.size2_out(0)
            self._check_function("valid", self.valid, nv, self.n_events)
            if len(self.valid_labels) != nv:
                raise ValueError(f"{self.name}: valid_labels needs {nv} labels (one per margin), "
                                 f"got {len(self.valid_labels)}")
        if self.sample_period is not None:
            lo, hi = SAMPLE_PERIOD_RANGE
            if not (isinstance(self.sample_period, (int, float)) and not isinstance(self.sample_period, bool)
                    and math.isfinite(self.sample_period) and self.sample_period > 0):
                raise ValueError(f"{self.name}: sample_period must be a finite number > 0 s, got {self.sample_period!r}")
            if not lo <= self.sample_period <= hi:
                raise ValueError(f"{self.name}: sample_period = {self.sample_period!r} s is outside [{lo:g}, {hi:g}] s")
        self._check_feedback()
        if not (isinstance(self.max_samples, int) and not isinstance(self.max_samples, bool)
                and 1 <= self.max_samples <= MAX_SAMPLES_LIMIT):
            raise ValueError(f"{self.name}: max_samples must be an int in [1, {MAX_SAMPLES_LIMIT}], "
                             f"got {self.max_samples!r}")
        if not (isinstance(self.notes, tuple) and all(isinstance(n, str) for n in self.notes)):
            raise ValueError(f"{self.name}: notes must be a tuple of str, got {self.notes!r}")
        if not isinstance(self.solver, SolverDefaults):
            raise ValueError(f"{self.name}: solver must be a SolverDefaults, got {self.solver!r}")
        t0, t1, h = self.default_experiment
        if not (t1 > t0 and h > 0):
            raise ValueError(f"{self.name}: default_experiment (start, stop, step) needs stop > start and step > 0, "
                             f"got {self.default_experiment}")
        for s in self.states + self.inputs + self.parameters:
            if not s.min <= s.start <= s.max:
                raise ValueError(f"{self.name}: start of {s.name} = {s.start} is outside [{s.min}, {s.max}]")
        names = [s.name for s in self.states + self.inputs + self.parameters + self.outputs + self.event_indicators]
        clash = sorted({n for n in names if names.count(n) > 1} | (set(names) & _RESERVED))
        if clash:
            raise ValueError(f"{self.name}: signal names must be unique and not reserved {sorted(_RESERVED)}; "
                             f"offending: {clash}")

    def _check_events(self):
        if self.indicator is None:
            if self.event_indicators or self.reset is not None:
                raise ValueError(f"{self.name}: event_indicators and reset need an indicator Function")
            return
        if self.sample_period is not None:
            raise ValueError(f"{self.name}: state events (indicator) are for continuous-time models, "
                             f"not for a discrete-time one (sample_period = {self.sample_period!r})")
        if not isinstance(self.indicator, ca.Function):
            raise ValueError(f"{self.name}: indicator must be a casadi.Function, got {type(self.indicator).__name__}")
        nz = self.indicator.numel_out(0) if self.indicator.n_out() == 1 else -1
        if nz < 1:
            raise ValueError(f"{self.name}: indicator must map (x, u, p) -> (z[nz >= 1])")
        if len(self.event_indicators) != nz:
            raise ValueError(f"{self.name}: event_indicators needs {nz} Signals (one per indicator), "
                             f"got {len(self.event_indicators)}")
        self._check_function("indicator", self.indicator, nz, 0)
        if self.reset is not None:
            self._check_function("reset", self.reset, len(self.states), nz)

    def _check_feedback(self):
        if not self.feedback:
            return
        if self.sample_period is None:
            raise ValueError(f"{self.name}: feedback pairs are for discrete-time models (set sample_period)")
        outs, ins = [s.name for s in self.outputs], [s.name for s in self.inputs]
        used = set()
        for pair in self.feedback:
            if not (isinstance(pair, tuple) and len(pair) == 2):
                raise ValueError(f"{self.name}: feedback entries must be (output, input) pairs, got {pair!r}")
            out, inp = pair
            if out not in outs or inp not in ins:
                raise ValueError(f"{self.name}: feedback pair {pair!r} needs an output of {outs} and an input of {ins}")
            if inp in used:
                raise ValueError(f"{self.name}: input {inp!r} is fed back twice")
            used.add(inp)

    def _check_function(self, label, fn, n_out, n_modes):
        nx, nu, n_p, _ = self.sizes
        if not isinstance(fn, ca.Function):
            raise ValueError(f"{self.name}: {label} must be a casadi.Function, got {type(fn).__name__}")
        shape = "(x, u, p)" if n_modes == 0 else "(x, u, p, m)"
        if fn.n_in() != (3 if n_modes == 0 else 4) or fn.n_out() != 1:
            raise ValueError(f"{self.name}: {label} must map {shape} -> (one output), "
                             f"got {fn.n_in()} inputs and {fn.n_out()} outputs")
        for i, (what, n) in enumerate((("x", nx), ("u", nu), ("p", n_p), ("m", n_modes))[:fn.n_in()]):
            if fn.numel_in(i) != n:
                raise ValueError(f"{self.name}: {label} input {i} ({what}) must have {n} elements, "
                                 f"got {fn.size_in(i)}")
        if fn.numel_out(0) != n_out:
            raise ValueError(f"{self.name}: {label} output must have {n_out} elements, got {fn.size_out(0)}")

    # -- derived ----------------------------------------------------------------------------------
    @property
    def sizes(self) -> tuple[int, int, int, int]:
        """``(nx, nu, np, ny)``."""
        return len(self.states), len(self.inputs), len(self.parameters), len(self.outputs)

    @property
    def is_discrete(self) -> bool:
        """True for a discrete-time model (``sample_period`` set)."""
        return self.sample_period is not None

    @property
    def has_solver(self) -> bool:
        """True when doStep integrates ODEs (continuous time with states): solver parameters exist."""
        return not self.is_discrete and len(self.states) > 0

    @property
    def has_model_exchange(self) -> bool:
        """Model Exchange is offered for continuous-time models (discrete ones are Co-Simulation only)."""
        return not self.is_discrete

    @property
    def n_valid(self) -> int:
        """Number of validity margins."""
        return 0 if self.valid is None else self.valid.numel_out(0)

    @property
    def n_events(self) -> int:
        """Number of event indicators (= modes)."""
        return len(self.event_indicators)

    def variable_table(self) -> VariableTable:
        """The :class:`~fmus.variables.VariableTable` of this model (single source of the FMU variables)."""
        vs: list[Variable] = []

        def add(**kw):
            vs.append(Variable(value_reference=len(vs), **kw))

        def integer(name, start, lo, hi, description):
            add(name=name, kind="tunable", causality="parameter", variability="tunable", initial="exact",
                unit=None, start=start, min=lo, max=hi, type="Integer", description=description)

        add(name="time", kind="independent", causality="independent", variability="continuous", initial=None,
            unit="s", start=None, min=None, max=None, description="simulation time")
        var = "discrete" if self.is_discrete else "continuous"
        x_vr0 = len(vs)
        for s in self.states:
            add(name=s.name, kind="state", causality="output" if s.name in self.state_outputs else "local",
                variability=var, initial="exact", unit=s.unit, start=float(s.start), min=_lim(s.min),
                max=_lim(s.max), description=s.description)
        if not self.is_discrete:
            for j, s in enumerate(self.states):
                add(name=f"der({s.name})", kind="derivative", causality="local", variability="continuous",
                    initial="calculated", unit=derivative_unit(s.unit), start=None, min=None, max=None,
                    description=f"time derivative of {s.name}", derivative_of=x_vr0 + j)
        for s in self.inputs:
            add(name=s.name, kind="input", causality="input", variability=var, initial=None, unit=s.unit,
                start=float(s.start), min=_lim(s.min), max=_lim(s.max), description=s.description)
        for s in self.parameters:
            fixed = s.name in self.fixed_parameters
            add(name=s.name, kind="fixed" if fixed else "tunable", causality="parameter",
                variability="fixed" if fixed else "tunable", initial="exact", unit=s.unit, start=float(s.start),
                min=_lim(s.min), max=_lim(s.max), description=s.description)
        for s in self.outputs:
            # a discrete-time output holds the last sample: a start value, no evaluation at initialization
            held = self.is_discrete
            add(name=s.name, kind="output", causality="output", variability=var,
                initial="exact" if held else "calculated", unit=s.unit, start=float(s.start) if held else None,
                min=None, max=None, description=s.description)
        for s in self.event_indicators:
            add(name=s.name, kind="indicator", causality="local", variability="continuous", initial="calculated",
                unit=s.unit, start=None, min=None, max=None,
                description=s.description or f"event indicator {s.name}: a state event where it crosses 0")
        if self.has_solver:
            sd = self.solver
            add(name="rel_tol", kind="tunable", causality="parameter", variability="tunable", initial="exact",
                unit=None, start=sd.rel_tol, min=1e-15, max=0.5, description="DOPRI5 relative tolerance")
            add(name="abs_tol", kind="tunable", causality="parameter", variability="tunable", initial="exact",
                unit=None, start=sd.abs_tol, min=1e-300, max=0.5, description="DOPRI5 absolute tolerance")
            integer("solver", _SOLVERS[sd.method], 1, 2,
                    "doStep solver: 1 = RK4 with n_substeps fixed sub-steps, 2 = Dormand-Prince 5(4)")
            integer("n_substeps", sd.n_substeps, 1, 100000, "RK4 sub-steps per communication step")
            integer("max_steps", sd.max_steps, 1, 100000000,
                    "DOPRI5 step budget per communication step (exceeded: Discard)")
        if self.is_discrete:
            integer("max_samples", self.max_samples, 1, MAX_SAMPLES_LIMIT,
                    "sample instants one doStep processes at most (more: Discard after max_samples whole samples)")
            if self.feedback:
                integer("free_run", 0, 0, 1, "1: each fed-back input is replaced by the output that predicts it "
                        f"({', '.join(f'{o} -> {i}' for o, i in self.feedback)}); 0: the inputs as given")
        return VariableTable(vs)

    def _input_vrs(self, with_parameters: bool) -> tuple[list[int], ...]:
        """Value references of the states and inputs (and parameters): the inputs (x, u, p) of every Function."""
        table = self.variable_table()
        groups = [[v.value_reference for v in table.of_kind("state")],
                  [v.value_reference for v in table.of_kind("input")]]
        if with_parameters:
            groups.append([v.value_reference for v in table.of_kind("fixed", "tunable")][: len(self.parameters)])
        return tuple(groups)

    @staticmethod
    def _dependencies(fn: ca.Function, groups: tuple[list[int], ...]) -> list[list[int]]:
        """Per output row of ``fn``, the sorted value references (of ``groups``, one per input) it depends on."""
        rows: list[list[int]] = [[] for _ in range(fn.numel_out(0))]
        for i, vrs in enumerate(groups):
            if not vrs:
                continue
            sp = fn.jac_sparsity(0, i)
            dense = np.array(ca.DM(sp, 1)).reshape(sp.size1(), sp.size2())
            for j, row in enumerate(rows):
                row += [vrs[c] for c in np.nonzero(dense[j])[0]]
        return [sorted(row) for row in rows]

    def structure(self) -> ModelStructure:
        """The ModelStructure dependencies from the CasADi Jacobian sparsity patterns.

        The held outputs of a discrete-time model depend on no current input or state (they were
        computed at the last sample) and are known at initialization (start values).
        """
        table = self.variable_table()
        dx_vrs = [v.value_reference for v in table.of_kind("derivative")]
        y_vrs = [v.value_reference for v in table.of_kind("output")]
        z_vrs = [v.value_reference for v in table.of_kind("indicator")]
        xu, xup = self._input_vrs(False), self._input_vrs(True)
        outputs = {table.vr(name): [table.vr(name)] for name in self.state_outputs}
        if self.is_discrete:
            outputs.update({vr: [] for vr in y_vrs})
        else:
            outputs.update(zip(y_vrs, self._dependencies(self.g, xu)))
        outputs = dict(sorted(outputs.items()))
        derivatives = dict(zip(dx_vrs, self._dependencies(self.f, xu))) if dx_vrs else {}
        initial = dict(zip(dx_vrs, self._dependencies(self.f, xup))) if dx_vrs else {}
        if not self.is_discrete:
            initial.update(zip(y_vrs, self._dependencies(self.g, xup)))
        indicators = dict(zip(z_vrs, self._dependencies(self.indicator, xu))) if z_vrs else {}
        return ModelStructure(outputs=outputs, derivatives=derivatives, initial_unknowns=dict(sorted(initial.items())),
                              event_indicators=indicators)

    def c_functions(self) -> list[ca.Function]:
        """The uniform C entry points (SX, dense, cse), all of ``(x, u, p, m)`` with ``m`` the modes (empty
        without events): ``mdl_f`` (xdot or x[k+1]), ``mdl_g`` (y), ``mdl_v`` (validity margins), ``mdl_z``
        (event indicators), ``mdl_r`` (the reset) and ``mdl_jvp`` (forward directional derivatives of
        xdot and y along ``(sx, su, sp)``)."""
        nx, nu, n_p, ny = self.sizes
        nz = self.n_events
        x, u, p, m = ca.SX.sym("x", nx), ca.SX.sym("u", nu), ca.SX.sym("p", n_p), ca.SX.sym("m", nz)
        sx, su, sp = ca.SX.sym("sx", nx), ca.SX.sym("su", nu), ca.SX.sym("sp", n_p)

        def call(fn):
            args = (x, u, p) if fn.n_in() == 3 else (x, u, p, m)
            return ca.densify(ca.vec(fn(*args)))

        xdot = call(self.f) if self.f is not None else ca.SX(0, 1)
        y = call(self.g)
        margin = call(self.valid) if self.valid is not None else ca.SX(0, 1)
        z = call(self.indicator) if self.indicator is not None else ca.SX(0, 1)
        x_plus = call(self.reset) if self.reset is not None else x
        w, dw = ca.vertcat(x, u, p), ca.vertcat(sx, su, sp)
        d_xdot = ca.densify(ca.jtimes(xdot, w, dw)) if nx else ca.SX(0, 1)
        d_y = ca.densify(ca.jtimes(y, w, dw))
        opts = {"cse": True}
        xupm, names = [x, u, p, m], ["x", "u", "p", "m"]
        return [
            ca.Function("mdl_f", xupm, [xdot], names, ["xdot"], opts),
            ca.Function("mdl_g", xupm, [y], names, ["y"], opts),
            ca.Function("mdl_v", xupm, [margin], names, ["margin"], opts),
            ca.Function("mdl_z", xupm, [z], names, ["z"], opts),
            ca.Function("mdl_r", xupm, [x_plus], names, ["x_plus"], opts),
            ca.Function("mdl_jvp", [*xupm, sx, su, sp], [d_xdot, d_y], [*names, "sx", "su", "sp"],
                        ["d_xdot", "d_y"], opts),
        ]

    def c_defines(self) -> list[str]:
        """The lines of ``model_config.h`` that the shared C core needs for events, sampling and feedback."""
        table = self.variable_table()
        z = table.of_kind("indicator")
        out = [f"#define NZ {len(z)}", "#define NZ_ALLOC (NZ > 0 ? NZ : 1)",
               f"#define VR_Z {z[0].value_reference if z else 0}", f"#define HAS_RESET {int(self.reset is not None)}",
               f"#define MAX_EVENTS_PER_STEP {MAX_EVENTS_PER_STEP}",
               f"#define MAX_EVENT_ITERATIONS {MAX_EVENT_ITERATIONS}",
               f"#define SAMPLE_PERIOD_MIN {SAMPLE_PERIOD_RANGE[0]!r}",
               f"#define SAMPLE_PERIOD_MAX {SAMPLE_PERIOD_RANGE[1]!r}"]
        if self.is_discrete:
            out.append(f"#define VR_MAXSAMPLES {table.vr('max_samples')}")
        out.append(f"#define N_FEEDBACK {len(self.feedback)}")
        if self.feedback:
            outs, ins = [s.name for s in self.outputs], [s.name for s in self.inputs]
            out += [f"#define VR_FREE_RUN {table.vr('free_run')}",
                    "static const int FEEDBACK_Y[N_FEEDBACK] = {" + ", ".join(str(outs.index(o)) for o, _ in self.feedback)
                    + "};",
                    "static const int FEEDBACK_U[N_FEEDBACK] = {" + ", ".join(str(ins.index(i)) for _, i in self.feedback)
                    + "};"]
        return out

    def semantics(self) -> list[str]:
        """What ``doStep`` (and Model Exchange) compute, as plain-text paragraphs for ``documentation/index.html``."""
        text = []
        if self.is_discrete:
            text.append(
                f"Discrete time, Co-Simulation only. Sample period Ts = {self.sample_period!r} s; the sample instants "
                "are t_k = t_start + k*Ts. A doStep from t to t + H processes, in order, every instant t_k in "
                "[t, t + H): it computes the outputs y(k) = g(x(k), u, p) and the next state x(k+1) = f(x(k), u, p) "
                "with the inputs u as set before the call (held over the step). The outputs hold y of the last "
                "processed sample: read after doStep(t_k, Ts) they are y(k), computed from the inputs at the "
                "step's start, so an importer that records outputs at the end of each step (fmpy, most masters) "
                "shows y(k) at time t_(k+1). No output depends directly on an input (ModelStructure lists no "
                "dependencies); before the first step the outputs hold their start values.")
            text.append(
                f"One doStep processes at most max_samples instants (tunable Integer, default {self.max_samples}): "
                "a longer step advances by max_samples whole samples, to the instant of the next unprocessed "
                "sample, and returns Discard with the reason logged; its time is the last successful time, from "
                "which the importer may continue. There is no ODE solver and there are no solver parameters.")
            if self.feedback:
                pairs = ", ".join(f"{o} replaces {i}" for o, i in self.feedback)
                text.append(
                    "free_run (tunable Integer, default 0): with 0 the inputs are used as given; with 1 the FMU "
                    f"feeds back its own estimate ({pairs}) in each sample's state update, and those inputs are "
                    "ignored, so that any importer can run the model in free run from the history held in its "
                    "states (set their start values to begin from measured history).")
        elif self.has_solver:
            text.append(
                "doStep integrates the model with the solver chosen by the Integer parameter solver: 1 = classical "
                "RK4 with n_substeps fixed sub-steps per communication step, 2 = Dormand-Prince 5(4) with rel_tol, "
                "abs_tol and a budget of max_steps steps per communication step (exceeded, or the tolerance cannot "
                "be met: Discard at the last successful time, with the reason logged). Model Exchange is offered "
                "as well: the importer integrates the derivatives.")
        else:
            text.append("No states: the outputs are functions of the inputs and parameters, evaluated when read "
                        "(direct feedthrough as declared in ModelStructure); doStep only advances the time.")
        if self.n_events:
            names = ", ".join(s.name for s in self.event_indicators)
            text.append(
                f"State events: {self.n_events} event indicators ({names}); the mode m_i of each is 1 while its "
                "indicator was > 0 at the last event, else 0, and is frozen between events, so the equations are "
                "smooth between them. At an event the event iteration runs: m := [z > 0], then the reset of the "
                "states, repeated until neither changes "
                f"(at most {MAX_EVENT_ITERATIONS} rounds, else Error). Model Exchange: numberOfEventIndicators / "
                "EventIndicator, GetEventIndicators (which offer z - 2.2e-308 while a mode is 0, so that leaving z = 0 "
                "upwards is a sign change for the importer's root finder), and the event iteration in NewDiscreteStates / "
                "UpdateDiscreteStates (valuesOfContinuousStatesChanged when the reset changed a state; no time "
                "events); CompletedIntegratorStep asks for event mode when an indicator's sign disagrees with its "
                "mode, so that no crossing is lost. Co-Simulation: doStep checks the indicators after every solver "
                "step, locates a crossing inside the step by re-running that step to trial end times (a bracketed "
                "Illinois root search, to 1e-12 s), runs the event iteration there and integrates on; inputs set "
                "between steps take effect by an event iteration at the step's start. More than "
                f"{MAX_EVENTS_PER_STEP} events in one doStep is a Discard at the last event. A crossing is seen "
                "at the end of a solver step: an indicator that crosses 0 and returns within one RK4 sub-step "
                "(H / n_substeps) or one DOPRI5 step goes unnoticed, so the sub-steps must be shorter than the "
                "time between such events.")
        return text + list(self.notes)

    def valid_dependencies(self) -> list[list[int]]:
        """Per validity margin, the value references of the states and inputs it depends on (for the log line)."""
        if self.valid is None:
            return []
        return self._dependencies(self.valid, self._input_vrs(False))

    def valid_inputs(self) -> list[int]:
        """The value references (states, inputs, parameters) that any validity margin depends on: setting
        one of them is what makes the C core check the margins again (``VALID_DEP`` in the generated header)."""
        if self.valid is None:
            return []
        return sorted({vr for row in self._dependencies(self.valid, self._input_vrs(True)) for vr in row})


def _lim(x: float) -> float | None:
    return None if math.isinf(x) else float(x)
