"""The 2-axis PAM arm as a Python object: :class:`PAMArm` (parameters, Functions, sampled simulation, equilibria).

>>> import numpy as np
>>> arm = PAMArm.default()
>>> x0 = arm.rest_state()
>>> xdot = np.asarray(arm.functions["ode"](x0, [5.0, 5.0], arm.parameter_vector))
>>> bool(np.abs(xdot).max() < 1e-9)             # the rest state is an equilibrium at neutral voltages
True
>>> sim = arm.simulate(np.full((3, 2), 5.0), dt=0.05)
>>> sim.t.tolist(), sim.x.shape
([0.0, 0.05, 0.1], (3, 10))
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import casadi as ca
import numpy as np

from symbolic.pam2.model import STATE_NAMES, model_functions, step_function
from symbolic.pam2.parameters import PAMParameters, load_parameters

__all__ = ["PAMArm", "PAMSimulation"]


@dataclass(frozen=True)
class PAMSimulation:
    """A sampled run of the arm: ``t[k] = t0 + k h``; ``x[k]`` and ``y[k]`` are measured at
    ``t[k]``, before the voltage ``u[k]`` is applied and held over ``[t[k], t[k+1])``.

    Attributes
    ----------
    t : ndarray (N,)   [s]
    u : ndarray (N, 2) [V]
    x : ndarray (N, 10) states (:data:`STATE_NAMES`)
    y : ndarray (N, 7) outputs (:data:`OUTPUT_NAMES`)
    x_end : ndarray (10,) state at ``t0 + N h``
    """

    t: np.ndarray
    u: np.ndarray
    x: np.ndarray
    y: np.ndarray
    x_end: np.ndarray

    def __iter__(self):
        return iter((self.t, self.y))


class PAMArm:
    """The 2-axis PAM arm: parameters, named casadi Functions and a sampled simulator.

    Parameters
    ----------
    params : PAMParameters
        A validated parameter set (:func:`load_parameters`).

    Examples
    --------
    A valve step: valve 1 above its neutral 5 V inflates the agonist of joint 1, which turns (rad):

    >>> import numpy as np
    >>> arm = PAMArm.default()
    >>> u = np.column_stack([np.full(40, 6.0), np.full(40, 5.0)])
    >>> sim = arm.simulate(u, dt=0.05)
    >>> sim.x.shape, bool(sim.x[-1, 0] > 0.05)
    ((40, 10), True)
    >>> arm.check_voltages([12.0, 5.0])
    Traceback (most recent call last):
    ...
    ValueError: u[0, 0] (u_1) = 12.0 V is outside the valve range [0.0, 10.0] V

    Attributes
    ----------
    functions : dict[str, casadi.Function]
        ``"ode"`` (x, u, p) -> xdot; ``"outputs"`` (x, u, p) -> y; ``"energy"`` (x, p) -> (T, V)
        [J]; ``"power"`` (x, u, p) -> (P_muscle, P_hysteresis, P_contact, P_viscous) [W];
        ``"muscle_force"`` (pressure, contraction, p) -> F [N]; ``"muscle_torque"`` (x, p) ->
        (tau_m [N m], F [N] of the four muscles); ``"kinematics"`` (q, p) -> (tip [m], J_tip, M).
    """

    def __init__(self, params: PAMParameters):
        self.params = params

    @classmethod
    def default(cls) -> "PAMArm":
        """The arm with the shipped parameter set "PAM2-A"."""
        return cls(load_parameters())

    @classmethod
    def from_toml(cls, path: str | Path) -> "PAMArm":
        """The arm with the parameters of a TOML file (format of ``symbolic/pam2/data/pam2.toml``)."""
        return cls(load_parameters(path))

    @cached_property
    def functions(self) -> dict[str, ca.Function]:
        """The named casadi Functions of :func:`symbolic.pam2.model.model_functions`."""
        return model_functions()

    @property
    def parameter_vector(self) -> np.ndarray:
        """The vector ``p`` passed to every Function (order of :data:`PARAMETER_NAMES`)."""
        return self.params.vector()

    @property
    def voltage_range(self) -> tuple[float, float]:
        """Valid valve voltages [V]."""
        return self.params.valve["voltage_min"], self.params.valve["voltage_max"]

    def rest_state(self) -> np.ndarray:
        """The state at rest for neutral voltages: hanging arm, both muscles of each pair at
        the neutral pressure, hysteresis relaxed. It is an equilibrium when the tip does not
        touch the pad (true for PAM2-A)."""
        p_n = self.params.valve["neutral_pressure"]
        return np.array([0.0, 0.0, 0.0, 0.0, p_n, p_n, p_n, p_n, 0.0, 0.0])

    def check_voltages(self, u: np.ndarray, name: str = "u") -> np.ndarray:
        """Return ``u`` as a float (N, 2) array, or raise if it is malformed or out of range.

        Raises
        ------
        ValueError
            Wrong shape, a non-finite entry, or a voltage outside [voltage_min, voltage_max];
            the message names the sample, the joint and the value.
        """
        u = np.asarray(u, dtype=float)
        if u.ndim == 1 and u.shape == (2,):
            u = u[None, :]
        if u.ndim != 2 or u.shape[1] != 2:
            raise ValueError(f"{name} must have shape (N, 2) (valve voltages u_1, u_2 in V), got {u.shape}")
        bad = ~np.isfinite(u)
        if bad.any():
            k, j = np.argwhere(bad)[0]
            raise ValueError(f"{name}[{k}, {j}] (u_{j + 1}) must be finite, got {u[k, j]}")
        lo, hi = self.voltage_range
        bad = (u < lo) | (u > hi)
        if bad.any():
            k, j = np.argwhere(bad)[0]
            raise ValueError(
                f"{name}[{k}, {j}] (u_{j + 1}) = {u[k, j]} V is outside the valve range [{lo}, {hi}] V")
        return u

    def step_function(self, substeps: int = 10) -> ca.Function:
        """The Function ``step`` (x, u, p, h) -> x_next: one sample of length h [s] with
        ``substeps`` RK4 sub-steps and the voltage held."""
        if not isinstance(substeps, (int, np.integer)) or substeps < 1:
            raise ValueError(f"substeps must be an integer >= 1, got {substeps!r}")
        return step_function(self.functions["ode"], int(substeps))

    def simulate(self, u, dt: float, x0=None, t0: float = 0.0, substeps: int = 10) -> PAMSimulation:
        """Simulate the arm under sampled valve voltages held over each sample (zero-order hold).

        Parameters
        ----------
        u : array_like (N, 2)
            Valve voltages [V], each within [voltage_min, voltage_max].
        dt : float
            Sampling period h [s]; sample k is at ``t0 + k dt``.
        x0 : array_like (10,), optional
            Initial state (default :meth:`rest_state`).
        t0 : float
            Time of the first sample [s].
        substeps : int
            RK4 sub-steps per sample (the default 10 at h = 0.05 s resolves the pressure lag,
            the contact and the Dahl element; see ``tests/test_pam_plant.py``).

        Returns
        -------
        PAMSimulation
        """
        u = self.check_voltages(u)
        if not (np.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be a positive sampling period in s, got {dt!r}")
        x0 = self.rest_state() if x0 is None else np.asarray(x0, dtype=float).reshape(-1)
        if x0.shape != (len(STATE_NAMES),) or not np.all(np.isfinite(x0)):
            raise ValueError(f"x0 must be 10 finite states {STATE_NAMES}, got {x0!r}")
        n = u.shape[0]
        step = self.step_function(substeps)
        sim = step.mapaccum("simulate", n)
        pvec = self.parameter_vector
        traj = np.asarray(sim(x0, u.T, np.tile(pvec[:, None], (1, n)), dt))
        xs = np.hstack([x0[:, None], traj])  # (10, N+1)
        outputs = self.functions["outputs"].map(n + 1)
        ys = np.asarray(outputs(xs, np.hstack([u.T, u.T[:, -1:]]), np.tile(pvec[:, None], (1, n + 1))))
        t = t0 + dt * np.arange(n)
        return PAMSimulation(t=t, u=u, x=xs[:, :n].T.copy(), y=ys[:, :n].T.copy(), x_end=xs[:, n].copy())

    def equilibrium(self, u, guess=None) -> np.ndarray:
        """The static state for constant voltages ``u`` (2,) [V]: pressures at their
        set-points, zero rates, relaxed hysteresis, and the angles where muscle torque, gravity
        and contact balance (Newton's method on the joint torques).

        Raises
        ------
        ValueError
            ``u`` out of range, or Newton does not converge (the residual is in the message).
        """
        u = self.check_voltages(u)[0]
        ode = self.functions["ode"]
        pvec = self.parameter_vector
        v = self.params.valve
        du = u - v["neutral_voltage"]
        p_set = np.clip(v["neutral_pressure"] + v["pressure_gain"] * np.array([du[0], -du[0], du[1], -du[1]]),
                        0.0, v["supply_pressure"])
        q = np.zeros(2) if guess is None else np.asarray(guess, dtype=float).copy()
        qs = ca.SX.sym("q", 2)
        acc = ode(ca.vertcat(qs, 0, 0, ca.DM(p_set), 0, 0), ca.DM(u), ca.DM(pvec))[2:4]
        res = ca.Function("res", [qs], [acc, ca.jacobian(acc, qs)])
        for _ in range(50):
            r, jac = (np.asarray(a) for a in res(q))
            r = r.ravel()
            if np.max(np.abs(r)) < 1e-10:
                break
            q = q - np.linalg.solve(jac, r)
        else:
            raise ValueError(f"no static equilibrium found for u = {u.tolist()} V: residual acceleration "
                             f"{np.max(np.abs(r)):.3g} rad/s^2 after 50 Newton steps")
        return np.concatenate([q, [0.0, 0.0], p_set, [0.0, 0.0]])
