"""The build: casadi Function + variable table -> C -> compiled library -> .fmu (FMI 2.0 / 3.0, CS + ME).

Any CasADi model becomes a standard FMU through one entry point:

1. describe it as an :class:`FmuModel` (:mod:`fmus.model`): the Functions
   ``f(x, u, p) -> xdot`` (or ``x[k+1]`` with ``sample_period``) and ``g(x, u, p) -> y``, one
   :class:`Signal` (name, unit, start, min, max, description) per scalar of x, u, p and y, the unit
   any string of the vocabulary :mod:`symbolic.units` (``"N.m/A"``, ``"m/s^2"`` -> ``"m/s2"``),
   optionally a validity hook ``valid(x, u, p) -> margins`` (valid iff all ``>= 0``);
2. ``build_fmu(model, fmi_version=2 or 3, out_dir=None, win64=False) -> Path`` compiles it
   (:mod:`fmus.codegen`, for a documented baseline ISA), zips it with its C sources and their build
   description (:mod:`fmus.package`), so that other tools can rebuild the binary, and writes a golden
   reference CSV beside it (:mod:`fmus.build` orchestrates). Everything is kept in a verified,
   content-addressed cache (:mod:`fmus.cache`, ``$PGK_COSIM_CACHE`` or ``~/.cache/pgk-cosim``) that
   rebuilds a damaged artefact instead of using it; each long stage logs one line on the ``fmus.*``
   loggers.

Example: a damped pendulum (the same path serves ``PAM2_Plant`` and ``NARX_<name>``)::

    import casadi as ca
    from fmus import FmuModel, Signal, build_fmu

    x, u, p = ca.SX.sym("x", 2), ca.SX.sym("u", 1), ca.SX.sym("p", 2)
    f = ca.Function("f", [x, u, p], [ca.vertcat(x[1], -p[0] * ca.sin(x[0]) - p[1] * x[1] + u[0])])
    g = ca.Function("g", [x, u, p], [p[0] * (1 - ca.cos(x[0])) + 0.5 * x[1] ** 2])
    model = FmuModel(
        name="Pendulum", f=f, g=g,
        states=(Signal("phi", "rad", start=0.5), Signal("omega", "rad/s")),
        inputs=(Signal("torque", "rad/s2", min=-10, max=10),),
        parameters=(Signal("g_over_l", "1/s2", start=9.81, min=0), Signal("damping", "1/s", start=0.1, min=0)),
        outputs=(Signal("energy", "J"),),
        state_outputs=("phi", "omega"),       # states that are also FMU outputs
    )
    fmu2 = build_fmu(model, fmi_version=2)    # .../Pendulum_fmi2.fmu
    fmu3 = build_fmu(model, fmi_version=3)    # .../Pendulum_fmi3.fmu

Every FMU offers Co-Simulation and Model Exchange (discrete-time models: Co-Simulation only),
FMU state get/set/serialize, directional derivatives from CasADi forward mode and a doStep solver
chosen by the tunable parameters ``solver`` (1 = RK4 with ``n_substeps``, 2 = Dormand-Prince 5(4)
with ``rel_tol``, ``abs_tol``, ``max_steps``; fmi2Discard / fmi3Discard at lastSuccessfulTime when the
tolerance cannot be met, never an FMI 3 early return). NaN/inf inputs, values outside ``[min, max]``,
invalid states (a failed validity margin), calls in the wrong state, NULL arrays and corrupt or foreign
FMU states return an error status with a log message naming the variable and the value; in Model
Exchange Event / Continuous-Time Mode a state outside the valid domain is a Discard (the importer's
integrator retries), and SetFMUstate is accepted after an Error (rollback). FreeInstance frees the FMU
states the importer did not free. Serialized states carry a format version and a CRC-32, and a
deserialized state is checked like an input (every variable finite and within its range).

State events: an ``indicator(x, u, p) -> z`` with a Signal per indicator, and ``f``, ``g`` of the modes
``m`` (``m_i = 1`` while ``z_i > 0`` at the last event) and an optional ``reset``; Model Exchange offers
the indicators and the event iteration, Co-Simulation locates the crossings inside doStep. Discrete-time
models compute ``y(k)`` inside doStep from the inputs at the step's start and hold it (no direct
feedthrough), at most ``max_samples`` samples per doStep; ``feedback`` pairs give a ``free_run`` switch.
:mod:`fmus.reference` is the same semantics in Python (the golden run).

The 6-PGK FMUs (:mod:`fmus.models.pgk6`)::

    from fmus.models.pgk6 import build_pgk6_fmus
    paths = build_pgk6_fmus(robot=None, fmi_versions=(2, 3), out_dir=None)
    # {"PGK6_Plant_fmi2": Path(".../PGK6_Plant_PGK_A_fmi2.fmu"), "PGK6_Plant_fmi3": Path,
    #  "PGK6_InverseDynamics_fmi2": Path, "PGK6_InverseDynamics_fmi3": Path}: keys by role,
    #  file and model names with the robot's tag

The PAM arm with its switches as state events (:mod:`fmus.models.pam2`)::

    from fmus.models.pam2 import build_pam2_fmus
    paths = build_pam2_fmus()        # {"PAM2_Plant_fmi2": Path, "PAM2_Plant_fmi3": Path}; events=False: smooth

A trained NARX network (weights dict) as ``NARX_<name>``, delay line as FMU state (:mod:`fmus.models.narx`)::

    from fmus.models.narx import build_narx_fmus
    paths = build_narx_fmus(model_dict, "pgk6", sample_period=0.01)   # {"NARX_pgk6_fmi2": Path, ...}

Load them with ``fmpy`` (``FMU2Slave`` / ``FMU3Slave``, ``simulate_fmu``) or any FMI importer.
"""

from fmus.build import build_fmu, build_fmus
from fmus.model import FmuModel, SolverDefaults
from fmus.variables import Signal, VariableTable

__all__ = ["FmuModel", "Signal", "SolverDefaults", "VariableTable", "build_fmu", "build_fmus"]
