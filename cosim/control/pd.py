"""Controllers of the 6-PGK robot: PD feedback designed with python-control, plus feedforward blocks.

The plant is linearised at the home pose with CasADi Jacobians of
``robot.functions["forward_dynamics"]`` (state ``x = [pose, vel]``, input the deviation of the
six motor forces from the gravity-balancing forces ``Qm0`` at home, output the pose) and
turned into a ``control.StateSpace``. The state-feedback gain ``K = [Kp, Kd]`` (6 x 12) comes
from LQR (``control.lqr``) or pole placement (``control.place``); the control law is

``Qm = ff + Kp (pose_ref - pose) + Kd (vel_ref - vel)``

with ``ff = Qm0`` for "PD alone", the inverse-dynamics forces of the reference for computed-torque
feedforward, or the NARX estimate for NARX feedforward.

>>> from symbolic.pgk6 import Robot
>>> gains = design_pd(Robot.default(), method="place", bandwidth=20.0)
>>> gains.Kp.shape, gains.Kd.shape
((6, 6), (6, 6))
>>> np.sort(gains.poles.real)[[0, -1]].round(6).tolist()     # the placed poles: -30 to -20 rad/s
[-30.0, -20.0]
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

from cosim.runtime.blocks import Block, Port, Status
from symbolic.conventions import POSE_UNITS, VEL_UNITS

__all__ = ["PDGains", "PDBlock", "linearize_at_home", "design_pd", "pd_block"]


@dataclass(frozen=True)
class PDGains:
    """A designed PD law.

    Attributes
    ----------
    Kp : numpy.ndarray, shape (6, 6)
        Pose-error gain (N/m on the translations, N/rad on the rotations).
    Kd : numpy.ndarray, shape (6, 6)
        Velocity-error gain (N s/m, N s/rad).
    Qm0 : numpy.ndarray, shape (6,)
        Motor forces (N) that hold the platform still at home (the linearisation point).
    plant : control.StateSpace
        The linearised plant (12 states, 6 inputs, 6 outputs).
    poles : numpy.ndarray
        Closed-loop poles ``eig(A - B K)`` (rad/s).
    method : str
        ``"lqr"`` or ``"place"``.
    """

    Kp: np.ndarray
    Kd: np.ndarray
    Qm0: np.ndarray
    plant: object
    poles: np.ndarray
    method: str


def linearize_at_home(robot, payload_mass: float | None = None):
    """Linearise the 6-PGK forward dynamics at the home pose and zero velocity.

    Parameters
    ----------
    robot : symbolic.pgk6.Robot
    payload_mass : float, optional
        Payload (kg); default the robot's parameter set.

    Returns
    -------
    plant : control.StateSpace
        ``x = [pose (m, rad), vel (m/s, rad/s)]``, ``u = Qm - Qm0`` (N), ``y = pose``.
    Qm0 : numpy.ndarray, shape (6,)
        Motor forces (N) in equilibrium at home.
    """
    import casadi as ca
    import control

    p = robot.params
    m = p.payload_mass if payload_mass is None else float(payload_mass)
    if not (np.isfinite(m) and m >= 0):
        raise ValueError(f"payload_mass must be a finite mass >= 0 kg, got {payload_mass!r}")
    home = np.asarray(p.home_pose, dtype=float)
    zero = np.zeros(6)
    Qm0 = np.asarray(robot.inverse_dynamics(home, zero, zero, payload_mass=m), dtype=float).reshape(6)
    fd = robot.functions["forward_dynamics"]
    pose, vel, Qm = ca.SX.sym("pose", 6), ca.SX.sym("vel", 6), ca.SX.sym("Qm", 6)
    acc = fd(pose, vel, Qm, m, np.asarray(p.viscous, float), np.asarray(p.coulomb, float))
    jac = ca.Function("pgk6_linearization", [pose, vel, Qm], [ca.jacobian(acc, pose), ca.jacobian(acc, vel), ca.jacobian(acc, Qm), acc])
    Ap, Av, Bq, a0 = (np.array(v, dtype=float) for v in jac(home, zero, Qm0))
    if np.max(np.abs(a0)) > 1e-6:
        raise RuntimeError(f"home is not an equilibrium of the forward dynamics: acceleration {a0.ravel()} "
                           "with the inverse-dynamics forces")
    A = np.block([[np.zeros((6, 6)), np.eye(6)], [Ap, Av]])
    B = np.vstack([np.zeros((6, 6)), Bq])
    C = np.hstack([np.eye(6), np.zeros((6, 6))])
    return control.ss(A, B, C, np.zeros((6, 6))), Qm0


def design_pd(robot, *, method: str = "lqr", payload_mass: float | None = None, pose_tolerance=None,
              velocity_tolerance=None, force_budget: float = 50.0, bandwidth: float = 30.0) -> PDGains:
    """Design the PD gains from the plant linearised at home.

    Parameters
    ----------
    robot : symbolic.pgk6.Robot
    method : {"lqr", "place"}
        ``"lqr"``: Bryson's rule, ``Q = diag(1/tol^2)``, ``R = I / force_budget^2``.
        ``"place"``: twelve distinct real closed-loop poles from ``-bandwidth`` to ``-1.5 bandwidth``.
    payload_mass : float, optional
        Payload (kg) of the design model.
    pose_tolerance : array_like of 6, optional
        Acceptable pose error (m, rad); default 1 mm and 5 mrad.
    velocity_tolerance : array_like of 6, optional
        Acceptable velocity error (m/s, rad/s); default 0.05 m/s and 0.25 rad/s.
    force_budget : float
        Acceptable force deviation per motor (N), > 0.
    bandwidth : float
        Pole-placement bandwidth (rad/s), > 0.

    Returns
    -------
    PDGains
    """
    import control

    if method not in ("lqr", "place"):
        raise ValueError(f"method must be 'lqr' or 'place', got {method!r}")
    ptol = np.array([1e-3] * 3 + [5e-3] * 3) if pose_tolerance is None else np.asarray(pose_tolerance, float)
    vtol = np.array([0.05] * 3 + [0.25] * 3) if velocity_tolerance is None else np.asarray(velocity_tolerance, float)
    for name, v in (("pose_tolerance", ptol), ("velocity_tolerance", vtol)):
        if v.shape != (6,) or not np.all(np.isfinite(v)) or np.any(v <= 0):
            raise ValueError(f"{name} must be 6 finite values > 0, got {v!r}")
    if not (np.isfinite(force_budget) and force_budget > 0):
        raise ValueError(f"force_budget must be a finite force > 0 N, got {force_budget!r}")
    if not (np.isfinite(bandwidth) and bandwidth > 0):
        raise ValueError(f"bandwidth must be a finite value > 0 rad/s, got {bandwidth!r}")
    plant, Qm0 = linearize_at_home(robot, payload_mass)
    A, B = np.asarray(plant.A), np.asarray(plant.B)
    if method == "lqr":
        Q = np.diag(np.concatenate([1.0 / ptol ** 2, 1.0 / vtol ** 2]))
        R = np.eye(6) / force_budget ** 2
        K, _, _ = control.lqr(plant, Q, R)
    else:
        poles = -bandwidth * np.linspace(1.0, 1.5, 12)
        with warnings.catch_warnings():
            # YT's robustness refinement may stop early; the poles are still placed (checked below)
            warnings.filterwarnings("ignore", message="Convergence was not reached")
            K = control.place(A, B, poles)
        placed = np.sort(np.linalg.eigvals(A - B @ np.asarray(K)).real)
        if not np.allclose(placed, np.sort(poles), rtol=1e-4):
            raise RuntimeError(f"pole placement missed the requested poles: got {placed}, wanted {np.sort(poles)}")
    K = np.asarray(K, dtype=float)
    cl = np.linalg.eigvals(A - B @ K)
    if np.max(cl.real) >= 0:
        raise RuntimeError(f"the designed loop is not stable: max real part of the poles {np.max(cl.real):.3g} >= 0")
    return PDGains(K[:, :6].copy(), K[:, 6:].copy(), Qm0, plant, cl, method)


class PDBlock(Block):
    """The PD law ``Qm = ff + Kp (pose_ref - pose) + Kd (vel_ref - vel)`` as a block (see :func:`pd_block`).

    Evaluated with in-place numpy operations on views of the input buffer (no allocation per step).
    """

    def __init__(self, name: str, gains: PDGains, *, feedforward: bool = True, rate: int = 1):
        if not isinstance(gains, PDGains):
            raise ValueError(f"gains must be PDGains (from design_pd), got {type(gains).__name__}")
        ins = [Port("pose_ref", 6, POSE_UNITS), Port("vel_ref", 6, VEL_UNITS), Port("pose", 6, POSE_UNITS),
               Port("vel", 6, VEL_UNITS)]
        if feedforward:
            ins.append(Port("ff", 6, "N"))
        super().__init__(name, ins, [Port("Qm", 6, "N")], feedthrough=True, rate=rate)
        self.gains = gains
        # [pose_ref, vel_ref] - [pose, vel] is one subtraction because the ports are adjacent
        self._K = np.hstack([gains.Kp, gains.Kd])
        self._e = np.empty(12)
        self._f = np.empty(6)
        self._ref = self.u[0:12]
        self._meas = self.u[12:24]
        self._ff = self.u[24:30] if feedforward else np.asarray(gains.Qm0, dtype=float).copy()

    def setup(self, t0, h, n_steps):
        self._reset_inputs()
        self.evaluate(t0)

    def evaluate(self, t):
        np.subtract(self._ref, self._meas, out=self._e)
        np.dot(self._K, self._e, out=self._f)
        np.add(self._f, self._ff, out=self.y)

    def step(self, t, h):
        return Status.OK

    def native_kernel(self):
        """The same law in C (:func:`cosim.runtime.native.feedback_kernel`), for the compiled run loop."""
        from cosim.runtime.native import feedback_kernel

        return feedback_kernel(self._K, self._ref, self._meas, self._ff, self.y)


def pd_block(name: str, gains: PDGains, *, feedforward: bool = True, rate: int = 1) -> PDBlock:
    """The PD law as a block.

    Inputs: ``pose_ref`` (m, rad), ``vel_ref`` (m/s, rad/s), ``pose``, ``vel`` (measured) and,
    when ``feedforward``, ``ff`` (N). Output: ``Qm`` (N). Without feedforward the constant
    ``gains.Qm0`` takes its place ("PD alone" around the home equilibrium).
    """
    return PDBlock(name, gains, feedforward=feedforward, rate=rate)
