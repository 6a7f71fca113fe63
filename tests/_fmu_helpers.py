"""Shared helpers of the FMU tests: small models, cached builds and fmpy instances that always close."""

from __future__ import annotations

import contextlib
import csv
import functools
import io
import shutil
import tempfile

import casadi as ca
import numpy as np
from fmpy import extract, read_model_description
from fmpy.fmi2 import (FMU2Model, FMU2Slave, defaultCallbacks, fmi2CallbackFunctions, fmi2CallbackLoggerTYPE)
from fmpy.fmi3 import FMU3Model, FMU3Slave

from fmus import FmuModel, Signal, build_fmu
from fmus.model import SolverDefaults


def pendulum_model(**overrides) -> FmuModel:
    """A damped, driven pendulum: a small non-robot model through the same entry point."""
    x, u, p = ca.SX.sym("x", 2), ca.SX.sym("u", 1), ca.SX.sym("p", 2)
    xdot = ca.vertcat(x[1], -p[0] * ca.sin(x[0]) - p[1] * x[1] + u[0])
    energy = p[0] * (1 - ca.cos(x[0])) + 0.5 * x[1] ** 2
    kw = dict(
        name="Pendulum",
        f=ca.Function("f", [x, u, p], [xdot]),
        g=ca.Function("g", [x, u, p], [ca.vertcat(energy, u[0] * x[1])]),
        states=(Signal("phi", "rad", start=0.5, min=-3.0, max=3.0), Signal("omega", "rad/s")),
        inputs=(Signal("torque", "1/s", min=-10.0, max=10.0),),
        parameters=(Signal("g_over_l", "1/s", start=9.81, min=0.0, max=100.0),
                    Signal("damping", "1/s", start=0.1, min=0.0, max=10.0)),
        outputs=(Signal("energy", "J"), Signal("power", "W")),
        state_outputs=("phi", "omega"),
        fixed_parameters=("g_over_l",),
        valid=ca.Function("v", [x, u, p], [3.0 - ca.fabs(x[0])]),
        valid_labels=("3 - |phi|",),
        valid_message="pendulum beyond its stops",
        solver=SolverDefaults(n_substeps=2),
        default_experiment=(0.0, 1.0, 1e-2),
    )
    kw.update(overrides)
    return FmuModel(**kw)


def discrete_model() -> FmuModel:
    """A discrete-time model x[k+1] = a x[k] + b u[k], y = c x + d u (a 2-state filter)."""
    x, u, p = ca.SX.sym("x", 2), ca.SX.sym("u", 1), ca.SX.sym("p", 1)
    A = ca.DM([[0.9, 0.1], [-0.2, 0.8]])
    x_next = ca.mtimes(A, x) + ca.vertcat(0.0, 1.0) * u[0] * p[0]
    y = x[0] + 0.5 * u[0]
    return FmuModel(
        name="Filter2",
        f=ca.Function("f", [x, u, p], [x_next]),
        g=ca.Function("g", [x, u, p], [y]),
        states=(Signal("z_1", start=1.0), Signal("z_2")),
        inputs=(Signal("w", start=0.5),),
        parameters=(Signal("gain", start=2.0, min=0.0, max=10.0),),
        outputs=(Signal("y"),),
        sample_period=0.01,
        default_experiment=(0.0, 0.1, 0.01),
    )


BALL = dict(h0=1.0, gravity=9.81, restitution=0.7)


def ball_model(**overrides) -> FmuModel:
    """A bouncing ball, h'' = -g, with a state event at h = 0 that reverses the velocity (restitution e).

    The mode m of the indicator h is 0 below the floor: the reset ``v := -e v`` applies while m = 0 and the
    ball still falls, so the event iteration reaches a fixed point after one bounce.
    """
    x, u, p, m = ca.SX.sym("x", 2), ca.SX.sym("u", 0), ca.SX.sym("p", 2), ca.SX.sym("m", 1)
    h, v = x[0], x[1]
    kw = dict(
        name="BouncingBall",
        f=ca.Function("f", [x, u, p, m], [ca.vertcat(v, -p[0])]),
        g=ca.Function("g", [x, u, p, m], [ca.vertcat(h, v, p[0] * h + 0.5 * v ** 2)]),
        indicator=ca.Function("z", [x, u, p], [h]),
        reset=ca.Function("r", [x, u, p, m], [ca.vertcat(h, ca.if_else((m[0] == 0) * (v < 0), -p[1] * v, v))]),
        states=(Signal("h", "m", start=BALL["h0"]), Signal("v", "m/s")),
        parameters=(Signal("gravity", "m/s2", start=BALL["gravity"], min=0.0, max=100.0),
                    Signal("restitution", start=BALL["restitution"], min=0.0, max=1.0)),
        outputs=(Signal("height", "m"), Signal("velocity", "m/s"), Signal("energy", "J/kg")),
        event_indicators=(Signal("floor_gap", "m", description="height above the floor: a bounce where it crosses 0"),),
        default_experiment=(0.0, 2.0, 0.01),
    )
    kw.update(overrides)
    return FmuModel(**kw)


def ball_analytic(t, h0=BALL["h0"], gravity=BALL["gravity"], restitution=BALL["restitution"]):
    """Height and velocity of the bouncing ball at times ``t`` (before its Zeno time), and the impact times."""
    t = np.asarray(t, dtype=float)
    impacts, v_up = [np.sqrt(2 * h0 / gravity)], [restitution * np.sqrt(2 * h0 * gravity)]
    while len(impacts) < 60:
        impacts.append(impacts[-1] + 2 * v_up[-1] / gravity)
        v_up.append(restitution * v_up[-1])
    h, v = h0 - 0.5 * gravity * t ** 2, -gravity * t
    for tk, vk in zip(impacts, v_up):
        after = t >= tk
        h = np.where(after, vk * (t - tk) - 0.5 * gravity * (t - tk) ** 2, h)
        v = np.where(after, vk - gravity * (t - tk), v)
    return h, v, np.array(impacts)


@functools.lru_cache(maxsize=None)
def built(name: str, fmi_version: int):
    """Build once per process (and once per content hash on disk)."""
    if name == "Pendulum":
        return build_fmu(pendulum_model(), fmi_version)
    if name == "Filter2":
        return build_fmu(discrete_model(), fmi_version)
    if name == "BouncingBall":
        return build_fmu(ball_model(), fmi_version)
    from fmus.models.pgk6 import build_pgk6_fmus

    return build_pgk6_fmus(fmi_versions=(fmi_version,))[f"{name}_fmi{fmi_version}"]


def parse_reference(text: str) -> tuple[list[str], np.ndarray]:
    """Columns and rows of a reference CSV (a golden run: ``time`` then the outputs)."""
    rows = list(csv.reader(io.StringIO(text)))
    return rows[0], np.array(rows[1:], dtype=float)


def reference_beside(path) -> tuple[list[str], np.ndarray]:
    """The golden run written beside the FMU at ``path`` (``<name>_fmi<v>_ref.csv``)."""
    return parse_reference(path.with_name(path.stem + "_ref.csv").read_text())


@functools.lru_cache(maxsize=None)
def unzipped(path) -> str:
    """Extract an FMU once per process into a temporary folder (removed at exit)."""
    import atexit

    folder = extract(str(path), unzipdir=tempfile.mkdtemp(prefix="fmu_test_"))
    atexit.register(shutil.rmtree, folder, True)
    return folder


@functools.lru_cache(maxsize=None)
def description(path):
    return read_model_description(str(path))


class Log(list):
    """Captured log messages as ``(status, category, message)`` tuples."""

    def text(self) -> str:
        return "\n".join(m for _, _, m in self)


@contextlib.contextmanager
def instance(path, kind: str = "cs", logging_on: bool = False, name: str = "inst", **fmi3_options):
    """An fmpy instance of the FMU at ``path`` (kind "cs" or "me"), freed on exit, with a log capture.

    Yields ``(fmu, md, log)``; ``fmu`` is FMU2Slave/FMU2Model/FMU3Slave/FMU3Model, not yet initialized.
    """
    md = description(path)
    folder = unzipped(path)
    v3 = md.fmiVersion.startswith("3")
    ident = (md.coSimulation if kind == "cs" else md.modelExchange).modelIdentifier
    cls = {("cs", False): FMU2Slave, ("me", False): FMU2Model, ("cs", True): FMU3Slave, ("me", True): FMU3Model}[
        (kind, v3)]
    fmu = cls(guid=md.guid, unzipDirectory=folder, modelIdentifier=ident, instanceName=name)
    log = Log()
    if v3:
        def log_message(env, status, category, message):
            log.append((int(status), category.decode(), message.decode()))

        fmu.instantiate(loggingOn=logging_on, logMessage=log_message, **fmi3_options)
    else:
        def logger(env, inst, status, category, message):
            log.append((int(status), category.decode(), message.decode()))

        callbacks = fmi2CallbackFunctions()
        callbacks.logger = fmi2CallbackLoggerTYPE(logger)
        callbacks.allocateMemory = defaultCallbacks.allocateMemory
        callbacks.freeMemory = defaultCallbacks.freeMemory
        # No fmpy.logging.addLoggerProxy here: it keeps one process-wide logger and would steal the
        # messages of other instances. The glue never passes printf arguments ('%' is escaped).
        fmu._test_callbacks = callbacks  # keep the ctypes callback alive
        fmu.instantiate(callbacks=callbacks, loggingOn=logging_on)
    try:
        yield fmu, md, log
    finally:
        with contextlib.suppress(Exception):
            fmu.terminate()
        fmu.freeInstance()


def vrs(md, names):
    """Value references of ``names`` in the model description ``md``."""
    table = {v.name: v.valueReference for v in md.modelVariables}
    return [table[n] for n in names]


def init(fmu, md, start_time: float = 0.0, setup=None):
    """Enter and exit initialization (FMI 2 or 3), calling ``setup(fmu)`` inside initialization mode."""
    if md.fmiVersion.startswith("3"):
        fmu.enterInitializationMode(startTime=start_time)
    else:
        fmu.setupExperiment(startTime=start_time)
        fmu.enterInitializationMode()
    if setup is not None:
        setup(fmu)
    fmu.exitInitializationMode()


def set_real(fmu, md, vr, values):
    if md.fmiVersion.startswith("3"):
        fmu.setFloat64(vr, list(values))
    else:
        fmu.setReal(vr, list(values))


def get_real(fmu, md, vr) -> np.ndarray:
    if md.fmiVersion.startswith("3"):
        return np.array(fmu.getFloat64(vr))
    return np.array(fmu.getReal(vr))


def set_int(fmu, md, vr, values):
    if md.fmiVersion.startswith("3"):
        fmu.setInt32(vr, list(values))
    else:
        fmu.setInteger(vr, list(values))


def narx_one_step(path, U, Y, input_names, output_names, h: float) -> np.ndarray:
    """Feed a ``NARX_<name>`` FMU one sample per doStep, with the measured outputs ``y(k)`` as inputs named after
    the output channels (one-step-ahead use); returns its estimates ``y_hat(k)``, read after the doStep of
    sample ``k`` (they are computed from the inputs at the step's start and held), one row per sample."""
    got = []
    with instance(path) as (fmu, md, _):
        init(fmu, md)
        in_vr = vrs(md, [*input_names, *output_names])
        out_vr = vrs(md, [f"{n}_hat" for n in output_names])
        for k in range(len(U)):
            set_real(fmu, md, in_vr, [*U[k], *Y[k]])
            fmu.doStep(currentCommunicationPoint=h * k, communicationStepSize=h)
            got.append(get_real(fmu, md, out_vr))
    return np.array(got)
