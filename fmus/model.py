"""The model-description entry point: any CasADi model as states, inputs, parameters, outputs and equations.

A :class:`FmuModel` is everything the build needs to know about a model, independent of FMI:

- continuous time: ``xdot = f(x, u, p)``, ``y = g(x, u, p)``;
- discrete time (``sample_period`` set): ``x[k+1] = f(x[k], u[k], p)`` at ``t_k = t_start + k*Ts``,
  ``y = g(x, u, p)`` (e.g. a NARX network whose delay line is the FMU state);
- an optional validity hook ``margin = valid(x, u, p)``: the model is valid iff every margin is
  ``>= 0``; a negative margin is an FMI error whose log line names the margin, its value and the
  variables it depends on (e.g. the 6-PGK workspace test ``b^2 - c >= 0`` per leg, eq. (1)).

Ranges: every state, input and parameter carries ``min``/``max``; setting a value outside, or a
NaN/inf, is an FMI error that names the variable and the value.

An example (a damped pendulum) is in :class:`FmuModel`; :func:`fmus.build.build_fmu` turns it into an FMU.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from fmus.variables import Signal, Variable, VariableTable
from symbolic.units import derivative_unit

__all__ = ["FmuModel", "SolverDefaults", "ModelStructure"]

_SOLVERS = {"rk4": 1, "dopri5": 2}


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
        output vr -> vrs of the states and inputs it depends on (direct feedthrough = an input in it).
    derivatives : dict
        derivative vr -> vrs of the states and inputs it depends on.
    initial_unknowns : dict
        calculated vr -> vrs of the states, inputs and parameters it depends on at initialization.
    """

    outputs: dict
    derivatives: dict
    initial_unknowns: dict


@dataclass(frozen=True)
class FmuModel:
    """A CasADi model ready to become an FMU (see the module docstring).

    Parameters
    ----------
    name : str
        Model name and FMI ``modelIdentifier`` (a C identifier), e.g. ``"PGK6_Plant"``.
    g : casadi.Function
        ``(x[nx], u[nu], p[np]) -> (y[ny])``.
    f : casadi.Function or None
        ``(x, u, p) -> (xdot[nx])`` (or ``x[k+1]`` when ``sample_period`` is set); ``None`` when ``nx = 0``.
    states, inputs, parameters, outputs : tuple of Signal
        One :class:`~fmus.variables.Signal` per scalar of x, u, p and y, in vector order.
    state_outputs : tuple of str
        States also exposed as FMU outputs (causality ``output``, initial ``exact``).
    fixed_parameters : tuple of str
        Parameters that may only be set before initialization; the others are tunable.
    valid : casadi.Function or None
        ``(x, u, p) -> (margin[nv])``; valid iff all margins ``>= 0``.
    valid_labels : tuple of str
        One label per margin for the error message (e.g. ``"leg 3 b^2 - c"``).
    valid_message : str
        What a violation means, e.g. ``"pose outside the workspace"``.
    sample_period : float or None
        ``None`` for a continuous-time model, else ``Ts`` [s] of the discrete-time model.
    solver : SolverDefaults
        Start values of the doStep solver parameters (continuous models with states).
    description : str
        One line for ``modelDescription.xml``.
    default_experiment : tuple
        ``(start_time, stop_time, step_size)`` [s] of the ``DefaultExperiment`` and the golden run.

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

    def __post_init__(self):
        if not isinstance(self.name, str) or not self.name.isidentifier() or not self.name.isascii():
            raise ValueError(f"model name must be an ASCII C identifier, got {self.name!r}")
        for label in ("states", "inputs", "parameters", "outputs"):
            group = getattr(self, label)
            if not isinstance(group, tuple) or not all(isinstance(s, Signal) for s in group):
                raise ValueError(f"{self.name}: {label} must be a tuple of Signal, got {group!r}")
        nx, nu, n_p, ny = self.sizes
        if ny == 0:
            raise ValueError(f"{self.name}: a model needs at least one output Signal, got outputs=()")
        self._check_function("g", self.g, ny)
        if nx > 0 and self.f is None:
            raise ValueError(f"{self.name}: f is required when the model has {nx} states")
        if self.f is not None:
            self._check_function("f", self.f, nx)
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
            self._check_function("valid", self.valid, nv)
            if len(self.valid_labels) != nv:
                raise ValueError(f"{self.name}: valid_labels needs {nv} labels (one per margin), "
                                 f"got {len(self.valid_labels)}")
        if self.sample_period is not None:
            if not (isinstance(self.sample_period, (int, float)) and math.isfinite(self.sample_period)
                    and self.sample_period > 0):
                raise ValueError(f"{self.name}: sample_period must be a finite number > 0 s, got {self.sample_period!r}")
        if not isinstance(self.solver, SolverDefaults):
            raise ValueError(f"{self.name}: solver must be a SolverDefaults, got {self.solver!r}")
        t0, t1, h = self.default_experiment
        if not (t1 > t0 and h > 0):
            raise ValueError(f"{self.name}: default_experiment (start, stop, step) needs stop > start and step > 0, "
                             f"got {self.default_experiment}")
        for s in self.states + self.inputs + self.parameters:
            if not s.min <= s.start <= s.max:
                raise ValueError(f"{self.name}: start of {s.name} = {s.start} is outside [{s.min}, {s.max}]")
        names = [s.name for s in self.states + self.inputs + self.parameters + self.outputs]
        reserved = {"time", "solver", "n_substeps", "rel_tol", "abs_tol", "max_steps"}
        clash = sorted({n for n in names if names.count(n) > 1} | (set(names) & reserved))
        if clash:
            raise ValueError(f"{self.name}: signal names must be unique and not reserved {sorted(reserved)}; "
                             f"offending: {clash}")

    def _check_function(self, label, fn, n_out):
        nx, nu, n_p, _ = self.sizes
        if not isinstance(fn, ca.Function):
            raise ValueError(f"{self.name}: {label} must be a casadi.Function, got {type(fn).__name__}")
        if fn.n_in() != 3 or fn.n_out() != 1:
            raise ValueError(f"{self.name}: {label} must map (x, u, p) -> (one output), "
                             f"got {fn.n_in()} inputs and {fn.n_out()} outputs")
        for i, (what, n) in enumerate((("x", nx), ("u", nu), ("p", n_p))):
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

    def variable_table(self) -> VariableTable:
        """The :class:`~fmus.variables.VariableTable` of this model (single source of the FMU variables)."""
        vs: list[Variable] = []

        def add(**kw):
            vs.append(Variable(value_reference=len(vs), **kw))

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
            add(name=s.name, kind="output", causality="output", variability=var, initial="calculated",
                unit=s.unit, start=None, min=None, max=None, description=s.description)
        if self.has_solver:
            sd = self.solver
            add(name="rel_tol", kind="tunable", causality="parameter", variability="tunable", initial="exact",
                unit=None, start=sd.rel_tol, min=1e-15, max=0.5, description="DOPRI5 relative tolerance")
            add(name="abs_tol", kind="tunable", causality="parameter", variability="tunable", initial="exact",
                unit=None, start=sd.abs_tol, min=1e-300, max=0.5, description="DOPRI5 absolute tolerance")
            add(name="solver", kind="tunable", causality="parameter", variability="tunable", initial="exact",
                unit=None, start=_SOLVERS[sd.method], min=1, max=2, type="Integer",
                description="doStep solver: 1 = RK4 with n_substeps fixed sub-steps, 2 = Dormand-Prince 5(4)")
            add(name="n_substeps", kind="tunable", causality="parameter", variability="tunable", initial="exact",
                unit=None, start=sd.n_substeps, min=1, max=100000, type="Integer",
                description="RK4 sub-steps per communication step")
            add(name="max_steps", kind="tunable", causality="parameter", variability="tunable", initial="exact",
                unit=None, start=sd.max_steps, min=1, max=100000000, type="Integer",
                description="DOPRI5 step budget per communication step (exceeded: Discard)")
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
        """The ModelStructure dependencies from the CasADi Jacobian sparsity patterns."""
        table = self.variable_table()
        dx_vrs = [v.value_reference for v in table.of_kind("derivative")]
        y_vrs = [v.value_reference for v in table.of_kind("output")]
        xu, xup = self._input_vrs(False), self._input_vrs(True)
        outputs = {table.vr(name): [table.vr(name)] for name in self.state_outputs}
        outputs.update(zip(y_vrs, self._dependencies(self.g, xu)))
        outputs = dict(sorted(outputs.items()))
        derivatives = dict(zip(dx_vrs, self._dependencies(self.f, xu))) if dx_vrs else {}
        initial = dict(zip(dx_vrs, self._dependencies(self.f, xup))) if dx_vrs else {}
        initial.update(zip(y_vrs, self._dependencies(self.g, xup)))
        return ModelStructure(outputs=outputs, derivatives=derivatives, initial_unknowns=dict(sorted(initial.items())))

    def c_functions(self) -> list[ca.Function]:
        """The four uniform C entry points: ``mdl_f``, ``mdl_g``, ``mdl_v``, ``mdl_jvp`` (SX, dense, cse)."""
        nx, nu, n_p, ny = self.sizes
        x, u, p = ca.SX.sym("x", nx), ca.SX.sym("u", nu), ca.SX.sym("p", n_p)
        sx, su, sp = ca.SX.sym("sx", nx), ca.SX.sym("su", nu), ca.SX.sym("sp", n_p)
        xdot = ca.densify(ca.vec(self.f(x, u, p))) if self.f is not None else ca.SX(0, 1)
        y = ca.densify(ca.vec(self.g(x, u, p)))
        margin = ca.densify(ca.vec(self.valid(x, u, p))) if self.valid is not None else ca.SX(0, 1)
        z, dz = ca.vertcat(x, u, p), ca.vertcat(sx, su, sp)
        d_xdot = ca.densify(ca.jtimes(xdot, z, dz)) if nx else ca.SX(0, 1)
        d_y = ca.densify(ca.jtimes(y, z, dz))
        opts = {"cse": True}
        return [
            ca.Function("mdl_f", [x, u, p], [xdot], ["x", "u", "p"], ["xdot"], opts),
            ca.Function("mdl_g", [x, u, p], [y], ["x", "u", "p"], ["y"], opts),
            ca.Function("mdl_v", [x, u, p], [margin], ["x", "u", "p"], ["margin"], opts),
            ca.Function("mdl_jvp", [x, u, p, sx, su, sp], [d_xdot, d_y],
                        ["x", "u", "p", "sx", "su", "sp"], ["d_xdot", "d_y"], opts),
        ]

    def valid_dependencies(self) -> list[list[int]]:
        """Per validity margin, the value references of the states and inputs it depends on (for the log line)."""
        if self.valid is None:
            return []
        return self._dependencies(self.valid, self._input_vrs(False))


def _lim(x: float) -> float | None:
    return None if math.isinf(x) else float(x)

