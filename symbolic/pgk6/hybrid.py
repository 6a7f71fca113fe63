"""The grey-box inverse model of the 6-PGK: the motion its NARX lags carry, and nominal physics plus a NARX residual as
one casadi Function.

**Regressors with physical meaning.** A NARX regressor of pose lags (eq. (7) with ``n_Q = 0`` and input delay 0,
``pose(k), pose(k-1), ..``) carries the platform's velocity and acceleration: the derivatives at ``t_k`` of the
polynomial through the last ``n_qp`` samples are fixed linear combinations of them (backward differences,
:func:`difference_weights`), exact for polynomials of degree ``n_qp - 1``. With ``n_qp = 4``,
``vel(k) = (11 p(k) - 18 p(k-1) + 9 p(k-2) - 2 p(k-3)) / (6 T)`` and
``acc(k) = (2 p(k) - 5 p(k-1) + 4 p(k-2) - p(k-3)) / T^2``, both second-order accurate. Where the plant
measures the velocity (the ``vel_*`` outputs of ``PGK6_Plant``) it can enter as its own channel, and its lags
carry the acceleration. :class:`MotionLayout` is that choice: which channels, how many lags, and the linear map
from the lag regressor (column order of :mod:`symbolic.narx.regressors`) to the physical regressor
``[pose(k), vel(k), acc(k)]`` of eqs. (1)-(4).

**The hybrid model.** ``Qm_hat(k) = Qm_model(pose, vel, acc; payload) + r(pose, vel, acc)``: the nominal inverse
dynamics of :mod:`symbolic.pgk6.dynamics` at the motion the lags carry, plus a residual network ``r`` on the same
physical regressor (a NARX model dict of :mod:`symbolic.narx.schema` whose 18 channels are ``pose, vel, acc`` at
lag 0: a static map). Its model dict (:func:`validate_hybrid`)::

    {"format": "pgk-cosim-hybrid", "version": 1,
     "sample_time": T [s], "pose_lags": n_qp, "velocity_lags": n_v (0: no velocity channel),
     "payload_mass": mp of the physics [kg], "robot": {"name": str, "fingerprint": sha256 of the parameters},
     "residual": <NARX model dict on the 18 physical channels, input lags 1, delay 0, output lags 0>}

:func:`hybrid_step_function` turns it into ``hybrid_step(u_new, state, payload_mass, viscous, coulomb) ->
(Qm_hat, state_next, Qm_model, residual)``: a streaming step whose state is the delay line of the layout (the
layout of :func:`symbolic.narx.network.narx_step_function`), the one definition that the FMU
(:mod:`fmus.models.hybrid`) evaluates.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from symbolic.conventions import ACC_UNITS, POSE_NAMES, POSE_UNITS, VEL_UNITS
from symbolic.narx.regressors import RegressorSpec

__all__ = ["HYBRID_FORMAT", "HYBRID_VERSION", "FEATURE_NAMES", "FEATURE_UNITS", "difference_weights", "MotionLayout",
           "robot_fingerprint", "validate_hybrid", "hybrid_step_function"]

HYBRID_FORMAT = "pgk-cosim-hybrid"
HYBRID_VERSION = 1
#: The physical regressor of eqs. (1)-(4): pose, its rates and accelerations (names of the trajectory files).
FEATURE_NAMES: tuple[str, ...] = (tuple(POSE_NAMES) + tuple(f"{n}_dot" for n in POSE_NAMES)
                                  + tuple(f"{n}_ddot" for n in POSE_NAMES))
FEATURE_UNITS: tuple[str, ...] = tuple(POSE_UNITS) + tuple(VEL_UNITS) + tuple(ACC_UNITS)


def difference_weights(n_samples: int, order: int, sample_time: float) -> np.ndarray:
    """Weights ``w_j`` with ``d^order p / dt^order (t_k) ~= sum_j w_j p(k - j)``, ``j = 0 .. n_samples - 1``.

    The derivative at the newest sample of the polynomial through the ``n_samples`` newest samples (a
    backward difference), exact for polynomials of degree ``n_samples - 1``.

    >>> (difference_weights(3, 2, 0.1) * 0.01).round(12).tolist()        # (p0 - 2 p1 + p2) / T^2
    [1.0, -2.0, 1.0]
    >>> (difference_weights(4, 1, 1.0) * 6).round(12).tolist()
    [11.0, -18.0, 9.0, -2.0]
    """
    if isinstance(n_samples, bool) or not isinstance(n_samples, (int, np.integer)) or n_samples < order + 1:
        raise ValueError(f"a derivative of order {order} needs n_samples >= {order + 1}, got {n_samples!r}")
    if not (isinstance(sample_time, (int, float, np.floating)) and math.isfinite(sample_time) and sample_time > 0):
        raise ValueError(f"sample_time must be a finite number > 0 s, got {sample_time!r}")
    tau = -np.arange(n_samples, dtype=float)            # in units of T
    V = np.vander(tau, n_samples, increasing=True).T    # V[m, j] = tau_j^m
    rhs = np.zeros(n_samples)
    rhs[order] = math.factorial(order)
    return np.linalg.solve(V, rhs) / sample_time ** order


@dataclass(frozen=True)
class MotionLayout:
    """The channels and lags of an inverse-dynamics NARX and the motion they carry.

    Parameters
    ----------
    sample_time : float
        ``T`` [s] of the samples (the paper's 10 ms).
    pose_lags : int
        ``n_qp``: pose samples ``pose(k) .. pose(k - n_qp + 1)`` in the regressor (input delay 0).
    velocity_lags : int
        ``0``: no velocity channel, the pose lags carry the velocity (``n_qp >= 2``) and the acceleration
        (``n_qp >= 3``). ``n_v >= 1``: the measured velocity is a channel with ``n_v`` lags; it gives the
        velocity, and with ``n_v >= 2`` the acceleration (else the pose lags must, ``n_qp >= 3``).

    Examples
    --------
    >>> lay = MotionLayout(0.01, pose_lags=4)
    >>> lay.channel_names, lay.input_lags[:2], lay.n_features
    (('X', 'Y', 'Z', 'psi', 'phi', 'theta'), (4, 4), 24)
    >>> lay.feature_map().shape                      # (pose, vel, acc) = A @ lag regressor
    (18, 24)
    """

    sample_time: float
    pose_lags: int = 4
    velocity_lags: int = 0

    def __post_init__(self):
        T = self.sample_time
        if not (isinstance(T, (int, float, np.floating)) and math.isfinite(T) and T > 0):
            raise ValueError(f"sample_time must be a finite number > 0 s, got {T!r}")
        for name in ("pose_lags", "velocity_lags"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < (1 if name == "pose_lags" else 0):
                raise ValueError(f"{name} must be an int >= {1 if name == 'pose_lags' else 0}, got {v!r}")
        if self.velocity_lags == 0 and self.pose_lags < 3:
            raise ValueError(f"without a velocity channel the pose lags must carry the acceleration: pose_lags >= 3, "
                             f"got {self.pose_lags}")
        if self.velocity_lags == 1 and self.pose_lags < 3:
            raise ValueError(f"with one velocity lag the acceleration must come from the pose lags: pose_lags >= 3, "
                             f"got {self.pose_lags}")

    @property
    def has_velocity(self) -> bool:
        """The measured velocity is a channel."""
        return self.velocity_lags > 0

    @property
    def channel_names(self) -> tuple[str, ...]:
        """``X .. theta`` and, with a velocity channel, ``X_dot .. theta_dot``."""
        vel = tuple(f"{n}_dot" for n in POSE_NAMES) if self.has_velocity else ()
        return tuple(POSE_NAMES) + vel

    @property
    def channel_units(self) -> tuple[str, ...]:
        return tuple(POSE_UNITS) + (tuple(VEL_UNITS) if self.has_velocity else ())

    @property
    def n_channels(self) -> int:
        return 12 if self.has_velocity else 6

    @property
    def input_lags(self) -> tuple[int, ...]:
        """Per channel, the NARX input lags (input delay 0)."""
        return (self.pose_lags,) * 6 + ((self.velocity_lags,) * 6 if self.has_velocity else ())

    @property
    def spec(self) -> RegressorSpec:
        """The NARX regressor of the layout: these input lags, input delay 0, no output lags."""
        return RegressorSpec.create(self.n_channels, 6, self.input_lags, 0, 0)

    @property
    def max_lag(self) -> int:
        """``k0``: samples before the first complete regressor."""
        return self.spec.max_lag

    @property
    def n_features(self) -> int:
        """Columns of the lag regressor."""
        return self.spec.n_features

    def feature_map(self) -> np.ndarray:
        """``A`` (18 x n_features): ``[pose(k), vel(k), acc(k)] = A @ x`` for the lag regressor ``x``."""
        T = self.sample_time
        A = np.zeros((18, self.n_features))
        col = {(c, lag): i for i, (c, lag) in enumerate(self.spec.input_columns)}
        wv_p = difference_weights(self.pose_lags, 1, T) if self.pose_lags >= 2 else None
        wa_p = difference_weights(self.pose_lags, 2, T) if self.pose_lags >= 3 else None
        wa_v = difference_weights(self.velocity_lags, 1, T) if self.velocity_lags >= 2 else None
        for j in range(6):
            A[j, col[(j, 0)]] = 1.0
            if self.has_velocity:
                A[6 + j, col[(6 + j, 0)]] = 1.0
            else:
                for lag, w in enumerate(wv_p):
                    A[6 + j, col[(j, lag)]] = w
            if wa_v is not None:
                for lag, w in enumerate(wa_v):
                    A[12 + j, col[(6 + j, lag)]] = w
            else:
                for lag, w in enumerate(wa_p):
                    A[12 + j, col[(j, lag)]] = w
        return A

    def motion(self, U) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``pose, vel, acc`` (each (N - k0, 6)) carried by the channel series ``U`` (N, n_channels), aligned
        with ``U[k0:]``."""
        U = np.asarray(U, dtype=float)
        if U.ndim != 2 or U.shape[1] != self.n_channels or U.shape[0] <= self.max_lag:
            raise ValueError(f"channels must have shape (N > {self.max_lag}, {self.n_channels}) "
                             f"({', '.join(self.channel_names)}), got {U.shape}")
        X, _ = self.spec.build(U, np.zeros((U.shape[0], 6)))
        F = X @ self.feature_map().T
        return F[:, :6], F[:, 6:12], F[:, 12:]

    def to_dict(self) -> dict:
        return {"sample_time": float(self.sample_time), "pose_lags": int(self.pose_lags),
                "velocity_lags": int(self.velocity_lags)}


def robot_fingerprint(params) -> str:
    """SHA-256 of the robot's parameter fingerprint: what a hybrid model's physics was built for."""
    return hashlib.sha256(params.fingerprint().encode()).hexdigest()


def validate_hybrid(model: dict, *, params=None, source=None) -> tuple[MotionLayout, dict]:
    """Check a hybrid model dict (module docstring); return its layout and residual NARX dict.

    Raises
    ------
    ValueError
        A missing or malformed field, a residual whose channels or lags do not match the layout, or (with
        ``params``) a robot other than the one the model was made for. The message names ``source`` and the field.
    """
    from symbolic.narx.schema import validate

    where = f"{source}: " if source else "hybrid model: "
    if not isinstance(model, dict):
        raise ValueError(f"{where}must be a dict, got {type(model).__name__}")
    if model.get("format") != HYBRID_FORMAT or model.get("version") != HYBRID_VERSION:
        raise ValueError(f"{where}format/version must be {HYBRID_FORMAT!r}/{HYBRID_VERSION}, got "
                         f"{model.get('format')!r}/{model.get('version')!r}")
    for key in ("sample_time", "pose_lags", "velocity_lags", "payload_mass", "robot", "residual"):
        if key not in model:
            raise ValueError(f"{where}missing field {key!r}")
    try:
        layout = MotionLayout(float(model["sample_time"]), int(model["pose_lags"]), int(model["velocity_lags"]))
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{where}{exc}") from None
    mp = model["payload_mass"]
    if not (isinstance(mp, (int, float)) and math.isfinite(mp) and mp >= 0):
        raise ValueError(f"{where}payload_mass must be a mass >= 0 kg, got {mp!r}")
    residual = model["residual"]
    spec = validate(residual, header=False, source=source).spec
    if (spec.input_lags, spec.input_delay, spec.output_lags) != ((1,) * 18, (0,) * 18, (0,) * 6):
        raise ValueError(f"{where}the residual must be a static map of the 18 physical channels (input lags 1, delay "
                         f"0, output lags 0), got input lags {list(spec.input_lags)}, delay {list(spec.input_delay)}, "
                         f"output lags {list(spec.output_lags)}")
    if params is not None:
        want, got = robot_fingerprint(params), (model["robot"] or {}).get("fingerprint")
        if got != want:
            raise ValueError(f"{where}made for robot {model['robot'].get('name')!r} (fingerprint {str(got)[:12]}..), "
                             f"not for {params.name!r} ({want[:12]}..): its physics would be another robot's")
    return layout, residual


def hybrid_step_function(functions: dict, model: dict, *, params=None) -> ca.Function:
    """The hybrid model as one streaming step (module docstring).

    Parameters
    ----------
    functions : dict
        The robot's named Functions (:attr:`symbolic.pgk6.Robot.functions`); ``inverse_dynamics`` is used.
    model : dict
        The hybrid model dict (:func:`validate_hybrid`).
    params : RobotParameters, optional
        Checked against the model's robot fingerprint.

    Returns
    -------
    casadi.Function
        ``hybrid_step(u_new[n_c], state[n_s], payload_mass, viscous[6], coulomb[6]) -> (Qm_hat[6],
        state_next[n_s], Qm_model[6], residual[6])``: ``u_new`` the newest channel sample (pose, and velocity
        with a velocity channel), ``state`` the older samples, ``[s(k-1), .., s(k-k0)]`` channel by channel (the
        state layout of :func:`symbolic.narx.network.narx_step_function` for the layout's regressor).
    """
    from symbolic.narx.network import narx_regressor_function

    layout, residual = validate_hybrid(model, params=params)
    spec = layout.spec
    net = narx_regressor_function(residual)
    n_c, n_s = layout.n_channels, len(spec.state_columns)
    u_new, state = ca.SX.sym("u_new", n_c), ca.SX.sym("state", n_s)
    mp, visc, coul = ca.SX.sym("payload_mass"), ca.SX.sym("viscous", 6), ca.SX.sym("coulomb", 6)
    # entry j of the channel sample at lag l: the newest sample is the input, the older ones the state
    known = {(0, c): u_new[c] for c in range(n_c)}
    known.update({col: state[i] for i, col in enumerate(spec.state_columns)})
    x = ca.vertcat(*[known[col] for col in spec.sample_columns])
    motion = ca.mtimes(ca.DM(layout.feature_map()), x)
    Qm_model = functions["inverse_dynamics"](motion[0:6], motion[6:12], motion[12:18], mp, visc, coul)
    r = net(motion)
    state_next = ca.vertcat(*[known[(lag - 1, j)] for lag, j in spec.state_columns])
    return ca.Function("hybrid_step", [u_new, state, mp, visc, coul], [Qm_model + r, state_next, Qm_model, r],
                       ["u_new", "state", "payload_mass", "viscous", "coulomb"],
                       ["Qm_hat", "state_next", "Qm_model", "residual"])
