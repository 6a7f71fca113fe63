"""Identification-grade excitation of the 6-PGK: finite Fourier series per pose coordinate, and the observation matrix of
the base parameters whose condition number such a trajectory is designed for.

**Linear in the parameters.** Eqs. (3)-(4) are linear in the inertial and friction parameters once the
platform's inertia is written about the origin of the mobile frame (the standard rewrite of robot
identification). With ``h = M c`` (first moments, mobile frame) and ``J_O = J + M (|c|^2 I - c c^T)`` (the
``J_kl`` of eq. (3) moved from the centre of mass to the origin ``r``), the kinetic and potential energy of
the platform + payload are

    T_p = 1/2 M |r_dot|^2 + r_dot . (omega x R h) + 1/2 omega^T R J_O R^T omega,    V_p = g (M Z + (R h)_Z),

the sliders add ``1/2 m_i q_dot_i^2`` and ``m_i g S_iZ``, the uniform rods ``m_ri/6 (|v_S|^2 + v_S.v_P +
|v_P|^2)`` and ``m_ri g (S_iZ + P_iZ)/2`` (the same bodies as :mod:`symbolic.pgk6.dynamics`), and each actuator
the friction ``f_vi q_dot_i + f_ci tanh(q_dot_i / v_s)``. The Euler-Lagrange equations (3) of this Lagrangian,
mapped to the motors by eq. (4), give ``Qm = Y(pose, vel, acc) theta`` with the 34 parameters of
:data:`PARAMETER_NAMES`; ``Y`` is the casadi Jacobian of that ``Qm`` with respect to ``theta``
(:func:`regressor_function`), and :func:`parameter_vector` is the ``theta`` of a parameter set, so that
``Y theta`` is the robot's inverse dynamics.

**Base parameters.** Not every column of ``Y`` is independent over all motions (a payload and the sliders,
for instance, are not told apart by every combination). :class:`BaseRegressor` keeps the largest set of
columns that are independent on random samples of the workspace (a pivoted Gram-Schmidt in the order of
:data:`PARAMETER_NAMES`, so that physical parameters come first); the observation matrix ``W`` of a
trajectory stacks ``Y[:, base]`` over its samples, and its condition number (columns scaled to unit
norm, so that it does not depend on the parameters' units) is what an excitation minimises.

**Fourier series.** Each coordinate ``j`` moves as (Swevers et al.'s finite Fourier series)

    q_j(t) = q0_j + sum_l [a_jl / (w l) sin(w l t) - b_jl / (w l) cos(w l t)],   w = 2 pi / period,

so that ``q_dot_j = sum_l (a_jl cos + b_jl sin)`` and ``q_ddot_j = sum_l w l (b_jl cos - a_jl sin)`` are
analytic. :class:`FourierExcitation` starts at rest at its centre: ``sum_l a_jl = 0`` (``q_dot(0) = 0``),
``sum_l l b_jl = 0`` (``q_ddot(0) = 0``) and ``q0_j = centre_j + sum_l b_jl / (w l)``. The free coefficients
are the coordinates of ``a_j`` and ``b_j`` in orthonormal bases of those two null spaces (``L - 1`` each), so
that no harmonic is a slave of the others; being periodic, the series ends every period at rest at its centre
too.

Pure: casadi and numpy only. The optimisation (scipy) is :mod:`cosim.identification.excitation`.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from symbolic.conventions import N_LEGS, POSE_NAMES, angular_velocity_map, rotation_matrix
from symbolic.pgk6.kinematics import actuator_positions, platform_points_in_base
from symbolic.pgk6.parameters import RobotParameters

__all__ = ["PARAMETER_NAMES", "PARAMETER_GROUPS", "DEFAULT_GROUPS", "parameter_vector", "regressor_function",
           "BaseRegressor", "FourierExcitation", "condition_number"]

_LEGS = range(1, N_LEGS + 1)
#: The parameters in which eqs. (3)-(4) are linear, in the order of the columns of ``Y``:
#: the platform + payload mass ``M`` [kg], its first moments ``h = M c`` [kg m] and inertia about the origin
#: ``J_O`` [kg m^2] (mobile frame), the slider and rod masses [kg], and viscous [N s/m] and Coulomb [N] friction.
PARAMETER_NAMES: tuple[str, ...] = (
    ("M", "hx", "hy", "hz", "Jxx", "Jxy", "Jxz", "Jyy", "Jyz", "Jzz")
    + tuple(f"m_{i}" for i in _LEGS) + tuple(f"m_rod_{i}" for i in _LEGS)
    + tuple(f"viscous_{i}" for i in _LEGS) + tuple(f"coulomb_{i}" for i in _LEGS)
)
_N_THETA = len(PARAMETER_NAMES)
#: Groups of columns of ``Y``: the platform + payload (inertia about the origin), the sliders, the rods and friction.
PARAMETER_GROUPS: dict[str, tuple[int, ...]] = {
    "platform": tuple(range(0, 10)), "sliders": tuple(range(10, 16)), "rods": tuple(range(16, 22)),
    "viscous": tuple(range(22, 28)), "coulomb": tuple(range(28, 34))}
#: The groups of the paper's model (eq. (3) has no rods) and the actuator friction. Rods are opt-in: a uniform rod
#: is, to within a small cross term, two point masses at its ends, so its mass is nearly a combination of the
#: slider and platform columns and would dominate the condition number of any realistic motion.
DEFAULT_GROUPS = ("platform", "sliders", "viscous", "coulomb")


def parameter_vector(params: RobotParameters, payload_mass: float | None = None) -> np.ndarray:
    """``theta`` of a parameter set (order of :data:`PARAMETER_NAMES`), so that ``Y theta = Qm``.

    ``payload_mass`` (kg, default the set's) enters as a point mass at the centre of mass, as in
    :mod:`symbolic.pgk6.dynamics`: it changes ``M``, ``h`` and the parallel-axis part of ``J_O``.

    >>> from symbolic.pgk6.parameters import load_parameters
    >>> theta = parameter_vector(load_parameters())
    >>> theta[:2].tolist(), float(theta[4]), len(theta)        # M = m0 + mp, h = 0, Jxx about the origin
    ([6.0, 0.0], 0.0602, 34)
    """
    mp = params.payload_mass if payload_mass is None else float(payload_mass)
    M = float(params.platform_mass) + mp
    c = np.asarray(params.platform_com, dtype=float)
    J = np.asarray(params.platform_inertia, dtype=float) + M * (c @ c * np.eye(3) - np.outer(c, c))
    return np.concatenate([[M], M * c, J[[0, 0, 0, 1, 1, 2], [0, 1, 2, 1, 2, 2]], params.slider_masses,
                           params.rod_masses, params.viscous, params.coulomb]).astype(float)


def _lagrangian(pose, vel, theta, params: RobotParameters):
    """``L = T - V`` linear in ``theta`` (module docstring), and the slider rates ``q_dot``."""
    g = float(params.gravity)
    M, h = theta[0], theta[1:4]
    Jxx, Jxy, Jxz, Jyy, Jyz, Jzz = (theta[k] for k in range(4, 10))
    J_O = ca.vertcat(ca.horzcat(Jxx, Jxy, Jxz), ca.horzcat(Jxy, Jyy, Jyz), ca.horzcat(Jxz, Jyz, Jzz))
    R = rotation_matrix(pose[3], pose[4], pose[5])
    omega = ca.mtimes(angular_velocity_map(pose[3], pose[4], pose[5]), vel[3:6])
    r_dot = vel[0:3]
    Rh = ca.mtimes(R, h)
    T = 0.5 * M * ca.dot(r_dot, r_dot) + ca.dot(r_dot, ca.cross(omega, Rh)) \
        + 0.5 * ca.dot(omega, ca.mtimes([R, J_O, R.T, omega]))
    V = g * (M * pose[2] + Rh[2])
    q = actuator_positions(pose, params)
    q_dot = ca.jtimes(q, pose, vel)
    P = platform_points_in_base(pose, params)
    for i in range(N_LEGS):
        u = ca.DM(params.rail_directions[i])
        S = ca.DM(params.base_points[i]) + q[i] * u
        m_i, m_r = theta[10 + i], theta[16 + i]
        T += 0.5 * m_i * q_dot[i] ** 2
        V += m_i * g * S[2]
        v_S = q_dot[i] * u
        v_P = ca.jtimes(P[i], pose, vel)
        T += m_r / 6.0 * (ca.dot(v_S, v_S) + ca.dot(v_S, v_P) + ca.dot(v_P, v_P))
        V += m_r * g * 0.5 * (S[2] + P[i][2])
    return T - V, q, q_dot


def regressor_function(params: RobotParameters) -> ca.Function:
    """The regressor of the inverse dynamics, ``observation_regressor(pose, vel, acc) -> (Y)``, ``Y`` 6 x 34.

    ``Y = dQm/dtheta`` (casadi Jacobian) of the motor forces of eqs. (3)-(4) written linear in ``theta``
    (module docstring); ``Y @ parameter_vector(params)`` equals the robot's ``inverse_dynamics``. The
    geometry (eqs. (1)-(2)) and gravity are fixed by ``params``; its masses, inertia and friction are not
    used.
    """
    pose, vel, acc = ca.SX.sym("pose", 6), ca.SX.sym("vel", 6), ca.SX.sym("acc", 6)
    theta = ca.SX.sym("theta", _N_THETA)
    L, q, q_dot = _lagrangian(pose, vel, theta, params)
    p = ca.gradient(L, vel)
    Q = ca.jtimes(p, pose, vel) + ca.jtimes(p, vel, acc) - ca.gradient(L, pose)   # eq. (3)
    J_inv = ca.jacobian(q, pose)
    v_s = float(params.smoothing_velocity)
    friction = ca.vertcat(*[theta[22 + i] * q_dot[i] + theta[28 + i] * ca.tanh(q_dot[i] / v_s)
                            for i in range(N_LEGS)])
    Qm = ca.solve(J_inv.T, Q) + friction                                               # eq. (4)
    Y = ca.jacobian(Qm, theta)  # Qm is linear in theta, so Y does not depend on it
    return ca.Function("observation_regressor", [pose, vel, acc], [ca.densify(Y)], ["pose", "vel", "acc"], ["Y"],
                       {"cse": True})


def condition_number(W: np.ndarray) -> float:
    """2-norm condition number of ``W`` with its columns scaled to unit norm (inf if a column is zero or ``W`` is
    rank deficient)."""
    W = np.asarray(W, dtype=float)
    norms = np.linalg.norm(W, axis=0)
    if W.ndim != 2 or np.any(norms == 0) or not np.all(np.isfinite(W)):
        return float("inf")
    s = np.linalg.svd(W / norms, compute_uv=False)
    return float(s[0] / s[-1]) if s[-1] > 0 else float("inf")


class BaseRegressor:
    """The regressor ``Y`` of one robot geometry, its base parameters and the observation matrix of a motion.

    Parameters
    ----------
    params : RobotParameters
    evaluator : callable, optional
        The evaluator backend of :mod:`symbolic.evaluation` (default: :func:`~symbolic.evaluation.default_backend`,
        the generated C).
    samples : int
        Random workspace samples the base columns are chosen on.
    seed : int
        Seed of those samples.
    tolerance : float
        A column counts as dependent when less than ``tolerance`` of its (unit) norm is outside the span of
        the columns chosen before it.
    groups : tuple of str
        The parameter groups of :data:`PARAMETER_GROUPS` that are identified (default :data:`DEFAULT_GROUPS`);
        the others are taken as known.

    Examples
    --------
    >>> from symbolic.pgk6.parameters import load_parameters
    >>> from symbolic.evaluation import interpreted
    >>> reg = BaseRegressor(load_parameters(), evaluator=interpreted, samples=20)
    >>> len(reg.base_names), reg.base_names[:3]
    (28, ('M', 'hx', 'hy'))
    """

    def __init__(self, params: RobotParameters, *, evaluator=None, samples: int = 200, seed: int = 0,
                 tolerance: float = 1e-6, groups: tuple = DEFAULT_GROUPS):
        unknown = [g for g in groups if g not in PARAMETER_GROUPS]
        if unknown or not groups:
            raise ValueError(f"groups must be a non-empty subset of {list(PARAMETER_GROUPS)}, got {list(groups)!r}")
        self.groups = tuple(groups)
        self.params = params
        self.evaluator = evaluator
        self.samples = samples
        self.seed = seed
        self.tolerance = tolerance
        self._ev = None
        self._base = None

    @property
    def function(self) -> ca.Function:
        """The casadi Function of :func:`regressor_function`."""
        if not hasattr(self, "_function"):
            self._function = regressor_function(self.params)
        return self._function

    def _evaluator(self):
        if self._ev is None:
            from symbolic.evaluation import default_backend

            backend = default_backend() if self.evaluator is None else self.evaluator
            import hashlib

            tag = hashlib.sha256(self.params.fingerprint().encode()).hexdigest()[:10]
            self._ev = backend({"Y": self.function}, f"pgk6_regressor_{tag}")["Y"]
        return self._ev

    def regressor(self, pose, vel, acc) -> np.ndarray:
        """``Y`` at each sample: shape (N, 6, 34) for inputs (N, 6)."""
        pose, vel, acc = (np.atleast_2d(np.asarray(a, dtype=float)) for a in (pose, vel, acc))
        n = pose.shape[0]
        if not (pose.shape == vel.shape == acc.shape == (n, 6)):
            raise ValueError(f"pose, vel and acc must have shape (N, 6), got {pose.shape}, {vel.shape}, {acc.shape}")
        (Y,) = self._evaluator()(pose, vel, acc, n=n)
        return Y.reshape(n, _N_THETA, 6).transpose(0, 2, 1)  # casadi's column-major flattening

    @property
    def base_columns(self) -> tuple[int, ...]:
        """Indices (into :data:`PARAMETER_NAMES`) of the base parameters."""
        if self._base is None:
            self._base = self._choose_base()
        return self._base

    @property
    def base_names(self) -> tuple[str, ...]:
        """Names of the base parameters."""
        return tuple(PARAMETER_NAMES[k] for k in self.base_columns)

    def _choose_base(self) -> tuple[int, ...]:
        rng = np.random.default_rng(self.seed)
        home = np.asarray(self.params.home_pose, dtype=float)
        span = np.array([0.03, 0.03, 0.03, 0.1, 0.1, 0.1])
        pose = home + rng.uniform(-1, 1, (self.samples, 6)) * span
        vel = rng.uniform(-1, 1, (self.samples, 6)) * 0.3
        acc = rng.uniform(-1, 1, (self.samples, 6)) * 2.0
        W = self.regressor(pose, vel, acc).reshape(-1, _N_THETA)
        W = W / np.maximum(np.linalg.norm(W, axis=0), 1e-300)
        chosen: list[int] = []
        Qb = np.zeros((W.shape[0], 0))
        for k in sorted(i for g in self.groups for i in PARAMETER_GROUPS[g]):
            w = W[:, k] - Qb @ (Qb.T @ W[:, k])
            w = w - Qb @ (Qb.T @ w)  # twice is enough (Kahan)
            if np.linalg.norm(w) > self.tolerance:
                chosen.append(k)
                Qb = np.column_stack([Qb, w / np.linalg.norm(w)])
        return tuple(chosen)

    def observation_matrix(self, pose, vel, acc) -> np.ndarray:
        """``W``: ``Y[:, base]`` of every sample stacked, shape (6 N, n_base)."""
        return self.regressor(pose, vel, acc)[:, :, list(self.base_columns)].reshape(-1, len(self.base_columns))

    def condition(self, pose, vel, acc) -> float:
        """:func:`condition_number` of the observation matrix of a motion."""
        return condition_number(self.observation_matrix(pose, vel, acc))


def _rest_bases(L: int) -> tuple[np.ndarray, np.ndarray]:
    """Orthonormal bases (L x (L - 1)) of ``{a : sum_l a_l = 0}`` and ``{b : sum_l l b_l = 0}``."""
    out = []
    for row in (np.ones(L), np.arange(1.0, L + 1)):
        _, _, vt = np.linalg.svd(row[None, :])
        out.append(vt[1:].T)
    return out[0], out[1]


@dataclass(frozen=True)
class FourierExcitation:
    """A finite Fourier series per pose coordinate that starts (and ends each period) at rest at ``centre``.

    Parameters
    ----------
    period : float
        ``2 pi / w`` [s].
    centre : ndarray, shape (6,)
        The start pose [m, rad].
    a, b : ndarray, shape (6, L)
        Coefficients of the velocity, harmonics ``1 .. L`` [m/s, rad/s]; the first column must hold the
        rest-start conditions of the module docstring (:meth:`from_free` builds such coefficients).

    Examples
    --------
    >>> ex = FourierExcitation.from_free(10.0, [0, 0, 0.55, 0, 0, 0], 0.01 * np.ones(6 * 2 * 3), harmonics=4)
    >>> pose, vel, acc = ex.evaluate(np.array([0.0, 10.0]))
    >>> bool(np.allclose(pose, [[0, 0, 0.55, 0, 0, 0]] * 2) and np.allclose(vel, 0) and np.allclose(acc, 0))
    True
    """

    period: float
    centre: np.ndarray
    a: np.ndarray
    b: np.ndarray

    @property
    def harmonics(self) -> int:
        """``L``."""
        return int(self.a.shape[1])

    @property
    def omega(self) -> float:
        """The fundamental ``w`` [rad/s]."""
        return 2.0 * np.pi / self.period

    @staticmethod
    def n_free(harmonics: int) -> int:
        """Free coefficients of a series of ``harmonics`` harmonics: ``6 * 2 * (L - 1)``."""
        return 12 * (int(harmonics) - 1)

    @classmethod
    def from_free(cls, period: float, centre, free, *, harmonics: int) -> "FourierExcitation":
        """The series of the free coefficients ``free = [za.ravel(), zb.ravel()]``, ``za, zb`` of shape (6, L - 1):
        ``a = za Na^T`` and ``b = zb Nb^T`` with ``Na``, ``Nb`` orthonormal bases of the rest-start null spaces.

        Raises
        ------
        ValueError
            ``period <= 0``, ``harmonics < 2`` or ``free`` of the wrong length.
        """
        L = int(harmonics)
        if not (np.isfinite(period) and period > 0):
            raise ValueError(f"period must be > 0 s, got {period!r}")
        if L < 2:
            raise ValueError(f"harmonics must be >= 2 (the first one is fixed by the rest start), got {harmonics!r}")
        free = np.asarray(free, dtype=float).ravel()
        if free.size != cls.n_free(L):
            raise ValueError(f"free must have 12 (harmonics - 1) = {cls.n_free(L)} values, got {free.size}")
        centre = np.asarray(centre, dtype=float).reshape(6)
        Na, Nb = _rest_bases(L)
        half = 6 * (L - 1)
        a = free[:half].reshape(6, L - 1) @ Na.T   # every row in the null space of sum_l a_l (q_dot(0) = 0)
        b = free[half:].reshape(6, L - 1) @ Nb.T   # and of sum_l l b_l (q_ddot(0) = 0)
        return cls(float(period), centre, a, b)

    @property
    def free(self) -> np.ndarray:
        """The free coefficients (inverse of :meth:`from_free` for a series that starts at rest)."""
        Na, Nb = _rest_bases(self.harmonics)
        return np.concatenate([(self.a @ Na).ravel(), (self.b @ Nb).ravel()])

    @property
    def offset(self) -> np.ndarray:
        """``q0``: the constant term that puts ``q(0)`` at ``centre``."""
        ell = np.arange(1, self.harmonics + 1)
        return self.centre + (self.b / (self.omega * ell)).sum(axis=1)

    def evaluate(self, t) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``pose, vel, acc`` at the times ``t`` [s], each (N, 6), analytic."""
        t = np.asarray(t, dtype=float).ravel()
        ell = np.arange(1, self.harmonics + 1)
        wl = self.omega * ell
        s, c = np.sin(np.outer(t, wl)), np.cos(np.outer(t, wl))   # (N, L)
        pose = self.offset + s @ (self.a / wl).T - c @ (self.b / wl).T
        vel = c @ self.a.T + s @ self.b.T
        acc = c @ (self.b * wl).T - s @ (self.a * wl).T
        return pose, vel, acc

    def to_dict(self) -> dict:
        """JSON-ready: period [s], centre, a, b (names of the coordinates in :data:`symbolic.conventions.POSE_NAMES`)."""
        return {"period_s": self.period, "coordinates": list(POSE_NAMES), "centre": self.centre.tolist(),
                "a": self.a.tolist(), "b": self.b.tolist()}

    @classmethod
    def from_dict(cls, d: dict) -> "FourierExcitation":
        """Inverse of :meth:`to_dict` (the rest-start columns are taken as stored)."""
        a, b = np.asarray(d["a"], dtype=float), np.asarray(d["b"], dtype=float)
        if a.shape != b.shape or a.ndim != 2 or a.shape[0] != 6:
            raise ValueError(f"a and b must both have shape (6, L), got {a.shape} and {b.shape}")
        return cls(float(d["period_s"]), np.asarray(d["centre"], dtype=float).reshape(6), a, b)
