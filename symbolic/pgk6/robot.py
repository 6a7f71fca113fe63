"""The 6-PGK parallel robot: the Python face of its kinematics and dynamics.

>>> from symbolic.pgk6 import Robot
>>> robot = Robot.default()
>>> q = robot.ik(robot.params.home_pose)
>>> round(float(q[0]), 4)
0.1802

Every method takes one sample, shaped ``(6,)``, or a batch ``(N, 6)``, and answers in kind.
Numerical evaluation runs through the generated, compiled C of the named Functions in
:attr:`Robot.functions` (built once per robot and cached on disk by :mod:`fmus.codegen`).
Conventions (pose order, rotation, signs) are in :mod:`symbolic.conventions`.
"""

from __future__ import annotations

import hashlib
import math
import threading
from pathlib import Path

import casadi as ca
import numpy as np

from symbolic.conventions import POSE_NAMES
from symbolic.errors import ConvergenceError, WorkspaceError
from symbolic.evaluation import default_backend
from symbolic.pgk6.kinematics import characteristic_length, kinematics_functions
from symbolic.pgk6.dynamics import coulomb_is_modelled, dynamics_functions
from symbolic.pgk6.parameters import RobotParameters, load_parameters

__all__ = ["Robot"]

# Functions evaluated numerically (the rest stay symbolic-only helpers).
_NUMERIC = (
    "in_out", "ik", "jacobian", "actuators", "fk_residual",
    "mass_matrix", "energy", "inverse_dynamics", "forward_dynamics",
)


class Robot:
    """One 6-PGK robot built from a validated parameter set.

    Parameters
    ----------
    params : RobotParameters
        Geometry, inertia, friction and limits (see :mod:`symbolic.pgk6.parameters`).
    evaluator : callable, optional
        The evaluator backend (:mod:`symbolic.evaluation`): ``None`` for the default (generated C),
        :func:`symbolic.evaluation.interpreted` for CasADi's interpreter.
    dynamics : callable, optional
        ``dynamics(params) -> dict`` of the named dynamics Functions: ``None`` for the generated
        Newton-Euler model (:func:`symbolic.pgk6.dynamics.dynamics_functions`),
        :func:`symbolic.pgk6.lagrange.lagrange_functions` for the Lagrange reference.

    Notes
    -----
    ``payload_mass``, ``viscous`` and ``coulomb`` are inputs of the dynamics Functions, so they can
    be changed per call (keyword arguments) without rebuilding; they default to ``params``. A
    parameter set without Coulomb friction gets a model without the term (no ``tanh``): ``coulomb``
    must then stay zero (:attr:`models_coulomb`).

    *Threads.* One Robot may be shared by any number of threads. The Functions and evaluators are
    built once, under a lock, by the first call that needs them; after that no call takes a lock:
    each one works on arrays of its own, and the compiled evaluators copy single samples through
    buffers private to the calling thread (:class:`fmus.codegen.CompiledFunction`). A sample gives
    the same bits whether it is evaluated alone, in a batch, or in any chunk of a batch, in any
    thread. The compiled C runs without the GIL (its foreign-function call releases it), so threads
    working on chunks of a batch run in parallel. A pickled Robot leaves its evaluators behind (they hold loaded C);
    the copy makes its own on first use.

    Examples
    --------
    Forward kinematics inverts the inverse kinematics, and the motor forces that the inverse
    dynamics gives produce the acceleration they were computed for (eqs. (1)-(4)):

    >>> import numpy as np
    >>> robot = Robot.default()
    >>> pose = robot.params.home_pose + np.array([0.01, -0.02, 0.01, 0.05, 0.0, -0.03])
    >>> bool(np.allclose(robot.fk(robot.ik(pose)), pose, rtol=0, atol=1e-12))
    True
    >>> vel, acc = np.full(6, 0.1), np.array([0.5, 0.0, -0.3, 1.0, 0.2, 0.0])
    >>> Qm = robot.inverse_dynamics(pose, vel, acc)
    >>> Qm.shape, bool(np.allclose(robot.forward_dynamics(pose, vel, Qm), acc, rtol=0, atol=1e-9))
    ((6,), True)
    >>> robot.inverse_dynamics(np.tile(pose, (4, 1)), vel, acc).shape    # a batch of 4 samples
    (4, 6)
    """

    def __init__(self, params: RobotParameters, *, evaluator=None, dynamics=None):
        self.params = params
        self.evaluator = evaluator
        self.dynamics = dynamics
        self._functions: dict[str, ca.Function] | None = None
        self._evaluators: dict | None = None
        self._default_dyn: list[np.ndarray] | None = None
        self._models_coulomb: bool | None = None
        self._build_lock = threading.RLock()  # the first use builds the Functions and evaluators, once

    def __getstate__(self) -> dict:
        state = dict(self.__dict__)
        del state["_build_lock"]
        state["_evaluators"] = None  # a loaded C library does not pickle; rebuilt from the cache on first use
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._build_lock = threading.RLock()

    # -- construction -------------------------------------------------------------------------
    @classmethod
    def default(cls, *, evaluator=None) -> "Robot":
        """The shipped synthetic parameter set "PGK-A"."""
        return cls(load_parameters(), evaluator=evaluator)

    @classmethod
    def from_toml(cls, path: str | Path, *, evaluator=None) -> "Robot":
        """A robot from a parameter TOML file (format: :mod:`symbolic.pgk6.parameters`)."""
        return cls(load_parameters(path), evaluator=evaluator)

    def __repr__(self) -> str:
        return f"Robot({self.params.name!r})"

    @property
    def functions(self) -> dict[str, ca.Function]:
        """The named casadi Functions (SX): kinematics and dynamics, see the module docs."""
        if self._functions is None:
            with self._build_lock:
                if self._functions is None:
                    build = dynamics_functions if self.dynamics is None else self.dynamics
                    self._functions = {**kinematics_functions(self.params), **build(self.params)}
        return self._functions

    @property
    def evaluators(self) -> dict:
        """The numerical evaluators of the Functions, made on first use by the evaluator backend.

        By default (``evaluator=None``) that is the generated, compiled C of :mod:`fmus.codegen`
        (cached on disk), found through :func:`symbolic.evaluation.default_backend`; CasADi's
        interpreter where it is not installed.
        """
        if self._evaluators is None:
            with self._build_lock:
                if self._evaluators is None:
                    backend = default_backend() if self.evaluator is None else self.evaluator
                    tag = hashlib.sha256(self.params.fingerprint().encode()).hexdigest()[:10]
                    self._evaluators = backend({k: self.functions[k] for k in _NUMERIC}, f"pgk6_{tag}")
        return self._evaluators

    # -- kinematics ---------------------------------------------------------------------------
    def in_out(self, pose):
        """Coefficients ``(b, c)`` of eq. (1) at ``pose``."""
        x, single = _samples("pose", pose, 6)
        b, c = self._eval("in_out", single, x)
        return b, c

    def ik(self, pose) -> np.ndarray:
        """Inverse kinematics: slider displacements ``q`` [m] at ``pose`` (eq. 1, root ``b - sqrt(b^2 - c)``).

        Raises
        ------
        WorkspaceError
            A leg cannot reach the pose (``b^2 - c < 0``); the message names the leg, pose and value.
        """
        x, single = _samples("pose", pose, 6)
        (q,) = self._eval("ik", single, x)
        if not np.all(np.isfinite(q)):
            self._raise_unreachable(x)
        return q

    def fk(self, q, guess=None, tol: float = 1e-12, max_iter: int = 50) -> np.ndarray:
        """Forward kinematics: the pose with ``ik(pose) = q``, by damped Newton on eq. (1).

        Parameters
        ----------
        q : array_like (6,) or (N, 6)
            Slider displacements [m].
        guess : array_like (6,) or (N, 6), optional
            Starting pose; the home pose by default.
        tol : float
            Convergence tolerance on the max-norm of the residual of (1) [m^2].
        max_iter : int
            Newton iterations allowed.

        Raises
        ------
        ConvergenceError
            No convergence within ``max_iter``, or convergence to the other assembly branch; the
            error carries the residual.
        """
        qa, single = _samples("q", q, 6)
        if guess is None:
            g = np.broadcast_to(self.params.home_pose, qa.shape).copy()
        else:
            g, _ = _samples("guess", guess, 6)
            g = np.broadcast_to(g, qa.shape).copy()
        out = np.empty_like(qa)
        for k in range(qa.shape[0]):
            out[k] = self._fk_one(qa[k], g[k], tol, max_iter)
        return out[0] if single else out

    def _fk_one(self, q, pose, tol, max_iter):
        f = self.evaluators["fk_residual"]
        r, dr = f.call1(pose, q)
        norm = np.abs(r).max()
        for it in range(1, max_iter + 1):
            if norm <= tol:
                break
            step = np.linalg.lstsq(dr.reshape(6, 6, order="F"), -r, rcond=None)[0]
            lam = 1.0
            while True:  # halve the step until the residual decreases (damping)
                trial = pose + lam * step
                r_t, dr_t = f.call1(trial, q)
                n_t = np.abs(r_t).max()
                if np.isfinite(n_t) and n_t < norm:
                    pose, r, dr, norm = trial, r_t, dr_t, n_t
                    break
                lam *= 0.5
                if lam < 1e-6:
                    raise ConvergenceError(
                        f"forward kinematics stalled at iteration {it} for q = {q.tolist()}: "
                        f"residual {norm:.3e} > tol {tol:.1e}", norm, it, pose)
        else:
            if norm > tol:
                raise ConvergenceError(
                    f"forward kinematics did not converge in {max_iter} iterations for q = {q.tolist()}: "
                    f"residual {norm:.3e} > tol {tol:.1e}", norm, max_iter, pose)
        q_back = self.evaluators["ik"].call1(pose)[0]
        if not np.allclose(q_back, q, rtol=0.0, atol=1e-8):
            raise ConvergenceError(
                f"forward kinematics for q = {q.tolist()} converged (residual {norm:.1e}) to pose "
                f"{pose.tolist()} on the other assembly branch (ik gives {q_back.tolist()}); try a guess closer to the expected pose",
                float(np.abs(q_back - q).max()), max_iter, pose)
        return pose

    def jacobian(self, pose) -> np.ndarray:
        """``J`` of eq. (2), ``q_p_dot = J q_dot``: shape (6, 6) or (N, 6, 6)."""
        return self._jacobian_output(pose, 0)

    def jacobian_inverse(self, pose) -> np.ndarray:
        """``J_inv = dq/dq_p`` (the ``l_ij`` of eq. 4): shape (6, 6) or (N, 6, 6)."""
        return self._jacobian_output(pose, 1)

    def _jacobian_output(self, pose, which: int) -> np.ndarray:
        x, single = _samples("pose", pose, 6)
        M = _as_matrices(self._eval("jacobian", single, x)[which], single)
        if not np.all(np.isfinite(M)):
            self._raise_unreachable(x)
        return M

    def condition(self, pose) -> np.ndarray | float:
        """Conditioning measure: the 2-norm condition number of ``J_inv`` with its angular columns
        multiplied by the mean platform radius, so that all columns are in metres."""
        Ji = np.array(self.jacobian_inverse(pose))
        Ji[..., 3:] *= characteristic_length(self.params)
        c = np.linalg.cond(Ji)
        return float(c) if np.ndim(c) == 0 else c

    def actuators(self, pose, vel):
        """Slider positions and velocities ``(q, q_dot)`` at ``(pose, vel)``."""
        x, single = _samples("pose", pose, 6)
        v, _ = _samples("vel", vel, 6, n=x.shape[0])
        q, qd = self._eval("actuators", single, x, v)
        if not np.all(np.isfinite(q)):
            self._raise_unreachable(x)
        return q, qd

    def workspace_violations(self, pose) -> list[str]:
        """Every reason why ``pose`` is outside the workspace (empty list: inside).

        Checks reachability (``b^2 - c >= 0`` per leg), the stroke ``[q_min, q_max]`` per slider and
        the conditioning bound ``limits.max_condition``.
        """
        x, _ = _samples("pose", pose, 6)
        b, c = self._eval("in_out", False, x)
        disc = b * b - c
        lo, hi = self.params.stroke
        reachable = np.all(disc >= 0.0, axis=1)
        q = b - np.sqrt(np.where(disc >= 0.0, disc, 0.0))
        cond = np.full(x.shape[0], np.inf)
        if reachable.any():
            cond[reachable] = np.atleast_1d(self.condition(x[reachable]))
        problems = []
        for k in np.flatnonzero(~reachable | np.any((q < lo) | (q > hi), axis=1)
                                | ~(cond <= self.params.max_condition)):
            where = f"sample {k}: " if x.shape[0] > 1 else ""
            if not reachable[k]:
                for i in np.flatnonzero(disc[k] < 0.0):
                    problems.append(f"{where}leg {i + 1} cannot reach pose {_fmt(x[k])}: "
                                    f"b^2 - c = {disc[k, i]:.6g} < 0")
                continue
            for i in np.flatnonzero((q[k] < lo) | (q[k] > hi)):
                problems.append(f"{where}slider {i + 1} at q = {q[k, i]:.6g} m is outside the stroke "
                                f"[{lo}, {hi}] m at pose {_fmt(x[k])}")
            if not cond[k] <= self.params.max_condition:
                problems.append(f"{where}cond(J) = {cond[k]:.4g} exceeds limits.max_condition = "
                                f"{self.params.max_condition:g} at pose {_fmt(x[k])}")
        return problems

    def check_workspace(self, pose) -> None:
        """Raise :class:`WorkspaceError` with the first violation of :meth:`workspace_violations`."""
        problems = self.workspace_violations(pose)
        if problems:
            more = f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""
            raise WorkspaceError(problems[0] + more, None, np.atleast_2d(pose)[0], np.nan)

    # -- dynamics -----------------------------------------------------------------------------
    def mass_matrix(self, pose, payload_mass: float | None = None) -> np.ndarray:
        """Task-space mass matrix ``d^2 T / d q_p_dot^2``: (6, 6) or (N, 6, 6)."""
        x, single = _samples("pose", pose, 6)
        (M,) = self._eval("mass_matrix", single, x, self._mp(payload_mass))
        return _as_matrices(M, single)

    def energy(self, pose, vel, payload_mass: float | None = None):
        """Kinetic and potential energy ``(T, V)`` [J] at ``(pose, vel)``."""
        x, single = _samples("pose", pose, 6)
        v, _ = _samples("vel", vel, 6, n=x.shape[0])
        T, V = self._eval("energy", single, x, v, self._mp(payload_mass))
        if not (np.all(np.isfinite(T)) and np.all(np.isfinite(V))):
            self._raise_unreachable(x)
        return (float(T[0]), float(V[0])) if single else (T[:, 0], V[:, 0])

    def inverse_dynamics(self, pose, vel, acc, payload_mass=None, viscous=None, coulomb=None) -> np.ndarray:
        """Motor forces ``Q_m`` [N] that produce ``acc`` at ``(pose, vel)``: eqs. (1)-(4).

        Parameters
        ----------
        pose, vel, acc : array_like (6,) or (N, 6)
            Platform pose [m, rad], its rates [m/s, rad/s] and second derivatives [m/s^2, rad/s^2].
        payload_mass : float, optional
            mp [kg]; ``params.payload_mass`` by default.
        viscous, coulomb : array_like (6,), optional
            Actuator friction [N s/m], [N]; ``params`` by default.
        """
        return self._dynamics("inverse_dynamics", pose, vel, ("acc", acc), payload_mass, viscous, coulomb)

    def forward_dynamics(self, pose, vel, Qm, payload_mass=None, viscous=None, coulomb=None) -> np.ndarray:
        """Platform acceleration ``q_p_ddot`` produced by the motor forces ``Qm`` [N] at ``(pose, vel)``."""
        return self._dynamics("forward_dynamics", pose, vel, ("Qm", Qm), payload_mass, viscous, coulomb)

    def _dynamics(self, name, pose, vel, third, payload_mass, viscous, coulomb) -> np.ndarray:
        """Evaluate ``name``(pose, vel, third, payload_mass, viscous, coulomb); a non-finite result is a
        :class:`WorkspaceError` naming the leg that cannot reach the pose."""
        if _finite_sample(pose) and _finite_sample(vel) and _finite_sample(third[1]):
            # one sample, already float64 (6,) and finite: straight to the per-sample C
            (out,) = self.evaluators[name].call1(pose, vel, third[1], *self._dyn_params(payload_mass, viscous, coulomb))
            if not math.isfinite(sum(out.tolist())):
                self._raise_unreachable(pose[None, :])
            return out
        x, single = _samples("pose", pose, 6)
        n = x.shape[0]
        v, _ = _samples("vel", vel, 6, n=n)
        w, _ = _samples(third[0], third[1], 6, n=n)
        (out,) = self._eval(name, single, x, v, w, *self._dyn_params(payload_mass, viscous, coulomb))
        if not math.isfinite(out.sum()):
            self._raise_unreachable(x)
        return out

    # -- helpers ------------------------------------------------------------------------------
    def _mp(self, payload_mass):
        mp = self.params.payload_mass if payload_mass is None else payload_mass
        mp = _finite_scalar("payload_mass", mp)
        if mp < 0.0:
            raise ValueError(f"payload_mass must be >= 0 kg, got {mp!r}")
        return np.array([mp])

    def _dyn_params(self, payload_mass, viscous, coulomb):
        if payload_mass is None and viscous is None and coulomb is None:
            if self._default_dyn is None:
                self._default_dyn = self._dyn_params(self.params.payload_mass, self.params.viscous,
                                                     self.params.coulomb)
            return self._default_dyn
        visc = self.params.viscous if viscous is None else viscous
        coul = self.params.coulomb if coulomb is None else coulomb
        out = [self._mp(payload_mass)]
        for name, val in (("viscous", visc), ("coulomb", coul)):
            a, single = _samples(name, val, 6)
            if not single:
                raise ValueError(f"{name} must have shape (6,), got {np.shape(val)}")
            if np.any(a < 0.0):
                raise ValueError(f"{name} must be >= 0, got {a[0].tolist()}")
            out.append(a[0])
        if np.any(out[2] != 0.0) and not self.models_coulomb:
            raise ValueError(f"coulomb = {out[2].tolist()} N, but robot {self.params.name!r} is modelled without "
                             "Coulomb friction (its parameter set has friction.coulomb = 0); give the parameter set "
                             "non-zero friction.coulomb to model and tune it")
        return out

    @property
    def models_coulomb(self) -> bool:
        """Whether the dynamics model the Coulomb friction (tunable by ``coulomb=``); see
        :func:`symbolic.pgk6.dynamics.coulomb_is_modelled`."""
        if self._models_coulomb is None:
            self._models_coulomb = coulomb_is_modelled(self.functions)
        return self._models_coulomb

    def _eval(self, name, single, *inputs):
        f = self.evaluators[name]
        if single:
            return _single(f, inputs)
        return f(*inputs, n=inputs[0].shape[0])

    def _raise_unreachable(self, x):
        b, c = self._eval("in_out", False, x)
        disc = b * b - c
        for k in range(x.shape[0]):
            bad = np.flatnonzero(~(disc[k] >= 0.0))
            if bad.size:
                i = int(bad[0])
                where = f" (sample {k})" if x.shape[0] > 1 else ""
                raise WorkspaceError(
                    f"leg {i + 1} cannot reach pose {_fmt(x[k])}{where}: b^2 - c = {disc[k, i]:.6g} < 0",
                    i + 1, x[k], disc[k, i])
        raise WorkspaceError(f"non-finite result at pose {_fmt(x[0])}", None, x[0], np.nan)


def _single(f, inputs):
    """One-sample evaluation; outputs shaped (nnz,) and scalars kept as (1,) arrays."""
    return f.call1(*[i[0] if i.ndim == 2 else i for i in inputs])


def _finite_sample(value, size: int = 6) -> bool:
    """Whether ``value`` is a float64 ndarray of shape ``(size,)`` with finite entries (the one-sample fast path).

    A NaN or an inf makes the sum non-finite; Python's sum of the list is faster than numpy's
    reductions on a few numbers. An overflowing sum of finite entries answers False: the caller
    then takes the full check.
    """
    return (type(value) is np.ndarray and value.shape == (size,) and value.dtype == np.float64
            and math.isfinite(sum(value.tolist())))


def _samples(name: str, value, size: int, n: int | None = None) -> tuple[np.ndarray, bool]:
    """Validate one sample ``(size,)`` or a batch ``(N, size)``; return ``(array (N, size), single)``."""
    if n in (None, 1) and _finite_sample(value, size):
        return value[None, :], True
    try:
        a = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be numeric with shape ({size},) or (N, {size}), got {value!r}") from exc
    if a.ndim == 1 and a.shape[0] == size:
        single = True
        a = a[None, :]
    elif a.ndim == 2 and a.shape[1] == size and a.shape[0] >= 1:
        single = False
    else:
        raise ValueError(f"{name} must have shape ({size},) or (N, {size}), got shape {a.shape}")
    if n is not None and a.shape[0] != n:
        if a.shape[0] == 1:
            a = np.broadcast_to(a, (n, size))
        else:
            raise ValueError(f"{name} has {a.shape[0]} samples, expected {n} (or one)")
    if not math.isfinite(a.sum()) and not np.all(np.isfinite(a)):  # one pass when all is finite (no mask array)
        k, j = np.argwhere(~np.isfinite(a))[0]
        label = POSE_NAMES[j] if name in ("pose", "guess") else str(j + 1)
        raise ValueError(f"{name} contains NaN or inf: {name}[{label}] = {float(a[k, j])!r}"
                         + (f" at sample {k}" if a.shape[0] > 1 else ""))
    return np.ascontiguousarray(a), single


def _finite_scalar(name: str, value) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a number, got {value!r}") from exc
    if not np.isfinite(v):
        raise ValueError(f"{name} must be finite, got {v!r}")
    return v


def _as_matrices(flat: np.ndarray, single: bool) -> np.ndarray:
    """CasADi's column-major flattening -> (6, 6) or (N, 6, 6)."""
    if single:
        return flat.reshape(6, 6, order="F")
    return flat.reshape(-1, 6, 6).transpose(0, 2, 1)


def _fmt(x) -> str:
    return "[" + ", ".join(f"{v:.6g}" for v in np.asarray(x).ravel()) + "]"
