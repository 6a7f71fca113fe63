"""Excitation design for identifying the 6-PGK: Fourier-series trajectories optimised for the condition number of the
observation matrix within stroke, velocity, acceleration and cond(J) limits, and the random multisine baseline.

The parametrisation, the regressor and the condition number are pure (:mod:`symbolic.pgk6.excitation`); this
module searches the coefficients with scipy's SLSQP. A design is a sequence of segments, each one period of a
:class:`~symbolic.pgk6.excitation.FourierExcitation` that starts and ends at rest at its own centre (by default the
home pose and home -/+ 5 cm in Z in turn, :func:`default_centres`, so that the data cover the workspace), joined by
rest-to-rest quintic moves: one C^2 trajectory (:func:`excitation_trajectory`) in the format of the paper's
trajectories (:class:`symbolic.pgk6.trajectories.Trajectory`, written by :mod:`cosim.io.trajectories`).

The problem of segment ``s`` (free coefficients ``x``, the rest-start null-space coordinates of every coordinate)::

    minimise   log cond([W_1; ..; W_s-1; W_s(x)])     W: observation matrix of the base parameters (greedy: the
                                                      segments before this one are fixed)
    subject to smooth-min over the samples of each family of normalised margins >= 0:
               the box about the centre, pose velocity and acceleration, slider stroke (both ends, less
               a margin), slider velocity, cond(J) (the robot's measure) and reachability (b^2 - c >= 0)

with the smooth minimum ``-log(sum exp(-rho m)) / rho`` (never above the true minimum). The start is a random
multisine with each coordinate scaled to its own limits (that is the baseline, :func:`random_multisine`); gradients
are forward differences of one combined evaluation, and the condition number of the stacked matrix comes from its
Gram matrix (one row and column per base parameter). SLSQP may stop outside the limits, so every result is checked
on a grid ten times finer than the constraints' and scaled back (towards the centre) until it keeps a small margin
there (:data:`_SAFETY`).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

from symbolic.conventions import POSE_NAMES
from symbolic.pgk6.excitation import BaseRegressor, FourierExcitation, condition_number
from symbolic.pgk6.trajectories import Trajectory

__all__ = ["ExcitationLimits", "ExcitationDesign", "excitation_margins", "design_excitation", "random_multisine",
           "excitation_trajectory", "default_centres", "quintic_transfer", "METHODS"]

METHODS = ("optimised", "multisine")
_FAMILIES = ("box", "velocity", "acceleration", "stroke", "slider_velocity", "condition", "reach")


@dataclass(frozen=True)
class ExcitationLimits:
    """Limits of an excitation trajectory.

    Parameters
    ----------
    box : tuple of 6 float
        Half-widths of the pose box about the centre [m, m, m, rad, rad, rad].
    max_velocity : tuple of 6 float
        Pose rates [m/s, rad/s].
    max_acceleration : tuple of 6 float
        Pose accelerations [m/s^2, rad/s^2].
    stroke_margin : float
        Distance [m] kept from both ends of the slider stroke.
    max_slider_velocity : float
        [m/s].
    max_condition : float or None
        Bound on cond(J) (:meth:`symbolic.pgk6.Robot.condition`); None: the robot's ``limits.max_condition``.
    """

    box: tuple = (0.07, 0.07, 0.09, 0.3, 0.15, 0.2)
    max_velocity: tuple = (0.25, 0.25, 0.25, 0.8, 0.8, 0.8)
    max_acceleration: tuple = (1.5, 1.5, 1.5, 4.0, 4.0, 4.0)
    stroke_margin: float = 0.02
    max_slider_velocity: float = 0.4
    max_condition: float | None = 150.0

    def __post_init__(self):
        for name in ("box", "max_velocity", "max_acceleration"):
            v = np.asarray(getattr(self, name), dtype=float)
            if v.shape != (6,) or not np.all(np.isfinite(v)) or np.any(v <= 0):
                raise ValueError(f"{name} must be 6 finite values > 0 (one per pose coordinate {list(POSE_NAMES)}), "
                                 f"got {getattr(self, name)!r}")
        for name in ("stroke_margin", "max_slider_velocity"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and np.isfinite(v) and v >= 0 and (v > 0 or name == "stroke_margin")):
                raise ValueError(f"{name} must be a finite number {'>= 0' if name == 'stroke_margin' else '> 0'}, "
                                 f"got {v!r}")
        if self.max_condition is not None and not (np.isfinite(self.max_condition) and self.max_condition > 1):
            raise ValueError(f"max_condition must be > 1 or None, got {self.max_condition!r}")

    def condition_bound(self, robot) -> float:
        """The cond(J) bound in force: :attr:`max_condition`, at most the robot's own."""
        own = float(robot.params.max_condition)
        return own if self.max_condition is None else min(float(self.max_condition), own)


def excitation_margins(robot, pose, vel, acc, limits: ExcitationLimits, centre) -> dict[str, np.ndarray]:
    """Normalised margins of a motion to every limit (>= 0 inside, < 0 outside), per family of :data:`_FAMILIES`.

    Each family maps to an array over the samples (and channels): e.g. ``"velocity"`` is
    ``1 - |vel| / max_velocity`` of shape (N, 6) and ``"stroke"`` is the distance to the nearer end of the
    stroke less the margin, over the usable half-stroke, (N, 6).
    """
    pose, vel, acc = (np.atleast_2d(np.asarray(a, dtype=float)) for a in (pose, vel, acc))
    centre = np.asarray(centre, dtype=float)
    lo, hi = (float(v) for v in robot.params.stroke)
    half = 0.5 * (hi - lo) - limits.stroke_margin
    m = {"box": 1.0 - np.abs(pose - centre) / np.asarray(limits.box),
         "velocity": 1.0 - np.abs(vel) / np.asarray(limits.max_velocity),
         "acceleration": 1.0 - np.abs(acc) / np.asarray(limits.max_acceleration)}
    b, c = robot.in_out(pose)
    disc = b * b - c
    m["reach"] = disc / np.maximum(np.abs(b) ** 2, 1e-12)
    if np.any(disc < 0):  # the kinematics below need every leg to reach: report the other families as violated
        bad = np.full((pose.shape[0], 6), -1.0)
        m.update(stroke=bad, slider_velocity=bad, condition=bad[:, 0])
        return m
    q = b - np.sqrt(disc)
    q_dot = np.einsum("nij,nj->ni", robot.jacobian_inverse(pose), vel)
    m["stroke"] = (np.minimum(q - lo, hi - q) - limits.stroke_margin) / half
    m["slider_velocity"] = 1.0 - np.abs(q_dot) / limits.max_slider_velocity
    m["condition"] = 1.0 - np.atleast_1d(robot.condition(pose)) / limits.condition_bound(robot)
    return m


def _smooth_min(values: np.ndarray, rho: float) -> float:
    """``-log(sum exp(-rho v)) / rho``: a smooth lower bound of ``min(v)``."""
    v = np.asarray(values, dtype=float).ravel()
    if not np.all(np.isfinite(v)):
        return -1.0
    lo = v.min()
    return float(lo - np.log(np.sum(np.exp(-rho * (v - lo)))) / rho)


def quintic_transfer(p0, p1, duration: float, t) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A rest-to-rest move from pose ``p0`` to ``p1`` in ``duration`` [s] (quintic time law): ``pose, vel, acc`` at
    the times ``t``."""
    tau = np.clip(np.asarray(t, dtype=float).ravel() / duration, 0.0, 1.0)
    s = tau ** 3 * (10 - 15 * tau + 6 * tau ** 2)
    ds = 30 * tau ** 2 * (1 - tau) ** 2 / duration
    dds = 60 * tau * (1 - tau) * (1 - 2 * tau) / duration ** 2
    d = np.asarray(p1, dtype=float) - np.asarray(p0, dtype=float)
    return np.asarray(p0, float) + np.outer(s, d), np.outer(ds, d), np.outer(dds, d)


@dataclass(frozen=True)
class ExcitationDesign:
    """A designed excitation: its segments and what they achieve.

    The trajectory (:func:`excitation_trajectory`) starts at rest at ``start``, moves to each segment's centre
    by a rest-to-rest quintic of ``transfer_time`` seconds (none where the centre does not change), runs the
    segment's period, and finally returns to ``start``.

    Attributes
    ----------
    method : {"optimised", "multisine"}
    segments : tuple of FourierExcitation
        One period each, in order.
    start : ndarray (6,)
        First and last pose of the trajectory.
    transfer_time : float
        [s] of each move between centres.
    limits : ExcitationLimits
    condition : float
        Condition number of the observation matrix of all segments together (:func:`condition_number`).
    segment_conditions : tuple of float
        The same per segment.
    min_margins : dict
        Per limit family, the smallest normalised margin over all segments on the check grid (>= 0).
    iterations : tuple of int
        Optimiser iterations per segment (0 for the multisine).
    base_names : tuple of str
        The base parameters of the observation matrix.
    seed : int
    notes : tuple of str
        What the optimiser had to give up, per segment.
    """

    method: str
    segments: tuple
    start: np.ndarray
    transfer_time: float
    limits: ExcitationLimits
    condition: float
    segment_conditions: tuple
    min_margins: dict
    iterations: tuple
    base_names: tuple
    seed: int
    notes: tuple = field(default=())

    def pieces(self) -> list:
        """``(kind, duration, series or (p0, p1))`` in time order: ``"segment"`` or ``"transfer"``."""
        out, here = [], np.asarray(self.start, float)
        for ex in self.segments:
            if not np.allclose(ex.centre, here, rtol=0, atol=1e-12):
                out.append(("transfer", self.transfer_time, (here, ex.centre)))
            out.append(("segment", ex.period, ex))
            here = ex.centre
        if not np.allclose(here, self.start, rtol=0, atol=1e-12):
            out.append(("transfer", self.transfer_time, (here, np.asarray(self.start, float))))
        return out

    @property
    def duration(self) -> float:
        """Total length [s], transfers included."""
        return float(sum(p[1] for p in self.pieces()))

    def to_dict(self) -> dict:
        """JSON-ready summary, the Fourier coefficients included."""
        return {"method": self.method, "seed": self.seed, "duration_s": self.duration,
                "start": np.asarray(self.start).tolist(), "transfer_time_s": self.transfer_time,
                "condition": self.condition, "segment_conditions": list(self.segment_conditions),
                "min_margins": dict(self.min_margins), "iterations": list(self.iterations),
                "base_parameters": list(self.base_names), "limits": asdict(self.limits), "notes": list(self.notes),
                "segments": [s.to_dict() for s in self.segments]}

    @classmethod
    def from_dict(cls, d: dict) -> "ExcitationDesign":
        """Inverse of :meth:`to_dict`."""
        lim = {k: (tuple(v) if isinstance(v, list) else v) for k, v in d["limits"].items()}
        return cls(method=d["method"], segments=tuple(FourierExcitation.from_dict(s) for s in d["segments"]),
                   start=np.asarray(d["start"], dtype=float), transfer_time=float(d["transfer_time_s"]),
                   limits=ExcitationLimits(**lim), condition=float(d["condition"]),
                   segment_conditions=tuple(float(v) for v in d["segment_conditions"]),
                   min_margins={k: float(v) for k, v in d["min_margins"].items()},
                   iterations=tuple(int(v) for v in d["iterations"]), base_names=tuple(d["base_parameters"]),
                   seed=int(d["seed"]), notes=tuple(d.get("notes", ())))


class _Segment:
    """The optimisation problem of one segment: objective and smooth constraints, evaluated once per ``x``."""

    def __init__(self, robot, regressor: BaseRegressor, limits, centre, period, harmonics, n_obj, n_con, rho,
                 gram=None):
        self.robot, self.regressor, self.limits = robot, regressor, limits
        self.gram = gram  # W^T W of the segments before this one: the objective is the condition of them all
        self.centre, self.period, self.harmonics = np.asarray(centre, float), float(period), int(harmonics)
        self.t_obj = period * np.arange(n_obj) / n_obj
        self.t_con = period * np.arange(n_con) / n_con
        self.rho = rho
        self._cache: dict[bytes, tuple[float, np.ndarray]] = {}

    def series(self, x) -> FourierExcitation:
        return FourierExcitation.from_free(self.period, self.centre, x, harmonics=self.harmonics)

    def constraints(self, ex: FourierExcitation, t) -> np.ndarray:
        m = excitation_margins(self.robot, *ex.evaluate(t), self.limits, self.centre)
        return np.array([_smooth_min(m[k], self.rho) for k in _FAMILIES])

    def log_condition(self, ex: FourierExcitation) -> float:
        W = self.regressor.observation_matrix(*ex.evaluate(self.t_obj))
        G = W.T @ W if self.gram is None else self.gram + W.T @ W
        f = float(np.log(_gram_condition(G)))
        return f if np.isfinite(f) else _OUTSIDE

    def evaluate(self, x) -> tuple[float, np.ndarray]:
        key = np.asarray(x, dtype=float).tobytes()
        hit = self._cache.get(key)
        if hit is None:
            ex = self.series(x)
            g = self.constraints(ex, self.t_con)
            reach = g[_FAMILIES.index("reach")] < 0 or g[_FAMILIES.index("stroke")] <= -1.0
            # outside the robot's reach the regressor is not defined: a constant cost, the constraints push back
            hit = self._cache[key] = (_OUTSIDE if reach else self.log_condition(ex), g)
            if len(self._cache) > 4096:
                self._cache.clear()
        return hit

    def jacobians(self, x, step=1e-6) -> tuple[np.ndarray, np.ndarray]:
        f0, g0 = self.evaluate(x)
        df, dg = np.empty(len(x)), np.empty((len(g0), len(x)))
        for i in range(len(x)):
            xi = np.array(x, dtype=float)
            h = step * max(1.0, abs(xi[i]))
            xi[i] += h
            f, g = self.evaluate(xi)
            df[i], dg[:, i] = (f - f0) / h, (g - g0) / h
        return df, dg


_OUTSIDE = 20.0  # log cond of a motion the regressor is not defined for (a leg out of reach)


def _gram_condition(G: np.ndarray) -> float:
    """:func:`condition_number` of a stacked ``W`` from its Gram matrix ``G = W^T W``: columns normalised by
    ``sqrt(diag G)``, the condition is the square root of the ratio of the extreme eigenvalues."""
    d = np.sqrt(np.diag(G))
    if not np.all(np.isfinite(G)) or np.any(d <= 0):
        return float("inf")
    lam = np.linalg.eigvalsh(G / np.outer(d, d))
    return float(np.sqrt(lam[-1] / lam[0])) if lam[0] > 0 else float("inf")


def _optimise(problem: _Segment, ex, max_iter, n_check, rounds, notes, s):
    """SLSQP from the feasible ``ex``, in ``rounds``: SLSQP may stop outside the limits, so each round's result is
    scaled back inside them (on the check grid) and the next round starts from there. Returns the best feasible
    series and the iterations used."""
    from scipy.optimize import minimize

    best = problem.log_condition(ex)
    n_it = 0
    for _ in range(rounds):
        cons = {"type": "ineq", "fun": lambda x: problem.evaluate(x)[1], "jac": lambda x: problem.jacobians(x)[1]}
        res = minimize(lambda x: problem.evaluate(x)[0], ex.free, jac=lambda x: problem.jacobians(x)[0],
                       constraints=[cons], method="SLSQP", options={"maxiter": int(max_iter), "ftol": 1e-6})
        n_it += int(res.nit)
        trial = _scaled(problem.series(res.x), _feasible_scale(problem.robot, problem.series(res.x), problem.limits,
                                                               n_check))
        f = problem.log_condition(trial)
        if not f < best - 1e-4:
            if n_it == int(res.nit):
                notes.append(f"segment {s + 1}: SLSQP did not improve on the multisine start ({res.message}); the "
                             "start is kept")
            break
        ex, best = trial, f
        if res.success and np.allclose(trial.a, problem.series(res.x).a):
            break
    else:
        notes.append(f"segment {s + 1}: {rounds} rounds of SLSQP, the last one scaled back into the limits")
    return ex, n_it


def _scaled(ex: FourierExcitation, factor: float) -> FourierExcitation:
    return FourierExcitation(ex.period, ex.centre, factor * ex.a, factor * ex.b)


def _min_margins(robot, segments, limits, n_check) -> dict[str, float]:
    out = {k: np.inf for k in _FAMILIES}
    for ex in segments:
        t = ex.period * np.arange(n_check + 1) / n_check
        m = excitation_margins(robot, *ex.evaluate(t), limits, ex.centre)
        for k in _FAMILIES:
            out[k] = min(out[k], float(np.min(m[k])))
    return out


#: Normalised margin kept on the check grid, so that no peak between two of its samples crosses a limit: a
#: band-limited signal sampled ``n`` times per period of its highest of ``L`` harmonics deviates from its samples
#: by at most about ``(pi L / n)^2 / 2`` of its amplitude (5e-4 for L = 10, n = 1000).
_SAFETY = 1e-3


def _feasible_scale(robot, ex: FourierExcitation, limits, n_check, steps: int = 30) -> float:
    """The largest factor in (0, 1] on the coefficients of ``ex`` that keeps it inside every limit by the margin
    :data:`_SAFETY` (bisection)."""
    def ok(s):
        return min(_min_margins(robot, [_scaled(ex, s)], limits, n_check).values()) >= _SAFETY

    if ok(1.0):
        return 1.0
    lo, hi = 0.0, 1.0
    for _ in range(steps):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if ok(mid) else (lo, mid)
    return lo


def _per_coordinate_fit(ex: FourierExcitation, limits, n_check) -> FourierExcitation:
    """Scale each coordinate's coefficients on their own to its tightest per-coordinate limit (box, velocity,
    acceleration), so that every coordinate uses its range; the coupled limits are left to :func:`_feasible_scale`."""
    t = ex.period * np.arange(n_check + 1) / n_check
    pose, vel, acc = ex.evaluate(t)
    use = np.max(np.stack([np.abs(pose - ex.centre).max(0) / np.asarray(limits.box),
                           np.abs(vel).max(0) / np.asarray(limits.max_velocity),
                           np.abs(acc).max(0) / np.asarray(limits.max_acceleration)]), axis=0)
    k = np.where(use > 0, 1.0 / np.maximum(use, 1e-300), 1.0)[:, None]
    return FourierExcitation(ex.period, ex.centre, k * ex.a, k * ex.b)


def _multisine_free(rng, harmonics: int) -> np.ndarray:
    """Free coefficients of a random-phase multisine: equal velocity amplitude on every harmonic, random phases,
    projected on the rest-start conditions."""
    L = int(harmonics)
    phase = rng.uniform(0.0, 2 * np.pi, (6, L))
    a, b = np.cos(phase), np.sin(phase)
    return FourierExcitation(1.0, np.zeros(6), a, b).free  # the free coordinates are the projection


def default_centres(robot, segments: int, spread=(0.0, 0.0, 0.05, 0.0, 0.0, 0.0)) -> np.ndarray:
    """Segment centres that spread the excitation over the workspace: the home pose and ``home -/+ spread``
    in turn (home, home - spread, home + spread, home, ...); (segments, 6)."""
    home = np.asarray(robot.params.home_pose, dtype=float)
    d = np.asarray(spread, dtype=float)
    return np.array([home + (0.0, -1.0, 1.0)[k % 3] * d for k in range(int(segments))])


def _check_transfers(start, centres, transfer_time, limits) -> None:
    """The rest-to-rest moves between consecutive centres must respect the velocity and acceleration limits: a
    quintic of ``d`` in ``T`` peaks at ``15/8 d / T`` and ``10 / sqrt(3) d / T^2``."""
    stops = [np.asarray(start, float), *centres, np.asarray(start, float)]
    for k in range(len(stops) - 1):
        d = np.abs(stops[k + 1] - stops[k])
        need = max(float(np.max(15 / 8 * d / np.asarray(limits.max_velocity))),
                   float(np.sqrt(np.max(10 / np.sqrt(3) * d / np.asarray(limits.max_acceleration)))))
        if need > transfer_time:
            raise ValueError(f"the move to centre {k + 1} (or back to the start) needs transfer_time >= {need:.3g} s "
                             f"to stay within the velocity and acceleration limits, got {transfer_time:g} s")


def _check_design_args(segments, period, harmonics, max_iter, transfer_time):
    if isinstance(segments, bool) or not isinstance(segments, (int, np.integer)) or segments < 1:
        raise ValueError(f"segments must be an int >= 1, got {segments!r}")
    for name, v in (("period", period), ("transfer_time", transfer_time)):
        if not (isinstance(v, (int, float)) and np.isfinite(v) and v > 0):
            raise ValueError(f"{name} must be > 0 s, got {v!r}")
    if isinstance(harmonics, bool) or not isinstance(harmonics, (int, np.integer)) or harmonics < 2:
        raise ValueError(f"harmonics must be an int >= 2, got {harmonics!r}")
    if isinstance(max_iter, bool) or not isinstance(max_iter, (int, np.integer)) or max_iter < 0:
        raise ValueError(f"max_iter must be an int >= 0, got {max_iter!r}")


def random_multisine(robot, *, segments: int = 6, period: float = 10.0, harmonics: int = 10,
                     limits: ExcitationLimits | None = None, seed: int = 0, centres=None, transfer_time: float = 2.0,
                     regressor=None, check_samples: int = 1000) -> ExcitationDesign:
    """The baseline: per segment, a random-phase multisine (equal velocity amplitude on every harmonic, projected on
    the rest start), each coordinate scaled to its own box, velocity and acceleration limits, then all together
    to the largest amplitude inside the coupled ones (stroke, slider velocity, cond(J)). Parameters as
    :func:`design_excitation`."""
    return _design(robot, "multisine", segments, period, harmonics, limits, seed, centres, transfer_time, regressor,
                   0, check_samples, 100, 200, 40.0, 0)


def design_excitation(robot, *, segments: int = 6, period: float = 10.0, harmonics: int = 10,
                      limits: ExcitationLimits | None = None, seed: int = 0, centres=None, transfer_time: float = 2.0,
                      regressor=None, max_iter: int = 20, rounds: int = 3, objective_samples: int = 50,
                      constraint_samples: int = 100, check_samples: int = 1000, rho: float = 40.0) -> ExcitationDesign:
    """Optimise ``segments`` Fourier-series periods for the condition number of the observation matrix.

    Parameters
    ----------
    robot : symbolic.pgk6.Robot
    segments : int
        Periods, each optimised from its own random multisine start, in turn: segment ``s`` minimises the condition
        number of the observation matrix of segments ``1 .. s`` together (greedy).
    period : float
        Length of one segment [s] (fundamental ``1 / period`` Hz).
    harmonics : int
        ``L`` >= 2; the highest frequency is ``L / period`` Hz.
    limits : ExcitationLimits, optional
    seed : int
        Seed of the multisine starts.
    centres : array_like (segments, 6), optional
        The pose each segment starts and ends at (its box is about it); :func:`default_centres` by default.
    transfer_time : float
        [s] of the rest-to-rest move between two centres.
    regressor : symbolic.pgk6.excitation.BaseRegressor, optional
        Reused between calls (its compiled C and base columns).
    max_iter, rounds : int
        SLSQP iterations per round, and rounds per segment (each from the previous result scaled back inside
        the limits).
    objective_samples, constraint_samples, check_samples : int
        Samples per period of the objective, of the constraints and of the final check.
    rho : float
        Sharpness of the smooth minimum of the constraints.

    Returns
    -------
    ExcitationDesign
    """
    return _design(robot, "optimised", segments, period, harmonics, limits, seed, centres, transfer_time, regressor,
                   max_iter, check_samples, objective_samples, constraint_samples, rho, rounds)


def _design(robot, method, segments, period, harmonics, limits, seed, centres, transfer_time, regressor, max_iter,
            n_check, n_obj, n_con, rho, rounds) -> ExcitationDesign:
    from threadpoolctl import threadpool_limits

    _check_design_args(segments, period, harmonics, max_iter, transfer_time)
    limits = ExcitationLimits() if limits is None else limits
    centres = default_centres(robot, segments) if centres is None else np.asarray(centres, dtype=float)
    if centres.shape != (segments, 6):
        raise ValueError(f"centres must have shape (segments, 6) = ({segments}, 6), got {centres.shape}")
    for k, c in enumerate(centres):
        problems = robot.workspace_violations(c)
        if problems:
            raise ValueError(f"centre {k + 1} of the excitation, {c.tolist()}, is outside the workspace: {problems[0]}")
    _check_transfers(robot.params.home_pose, centres, transfer_time, limits)
    regressor = BaseRegressor(robot.params) if regressor is None else regressor
    rng = np.random.default_rng(seed)
    out, iters, notes = [], [], []
    # thousands of SVDs of small matrices: a BLAS thread pool only adds its hand-over (and spins on a busy machine)
    with threadpool_limits(1):
        gram = None
        t_obj = period * np.arange(n_obj) / n_obj
        for s in range(segments):
            # greedy: each segment is optimised for the condition of all segments so far, itself included
            problem = _Segment(robot, regressor, limits, centres[s], period, harmonics, n_obj, n_con, rho, gram)
            ex = _per_coordinate_fit(problem.series(_multisine_free(rng, harmonics)), limits, n_check)
            ex = _scaled(ex, _feasible_scale(robot, ex, limits, n_check))
            n_it = 0
            if method == "optimised" and max_iter > 0:
                ex, n_it = _optimise(problem, ex, max_iter, n_check, rounds, notes, s)
            out.append(ex)
            iters.append(n_it)
            W_s = regressor.observation_matrix(*ex.evaluate(t_obj))
            gram = W_s.T @ W_s if gram is None else gram + W_s.T @ W_s
        W = [regressor.observation_matrix(*ex.evaluate(t_obj)) for ex in out]
        cond_all, cond_each = condition_number(np.vstack(W)), tuple(condition_number(w) for w in W)
    return ExcitationDesign(
        method=method, segments=tuple(out), start=np.asarray(robot.params.home_pose, dtype=float),
        transfer_time=float(transfer_time), limits=limits, condition=cond_all, segment_conditions=cond_each,
        min_margins=_min_margins(robot, out, limits, n_check), iterations=tuple(iters),
        base_names=regressor.base_names, seed=int(seed), notes=tuple(notes))


def excitation_trajectory(robot, design: ExcitationDesign, name: str, *, sample_time: float = 0.01) -> Trajectory:
    """The pieces of ``design`` joined into one trajectory sampled every ``sample_time`` [s], with its slider
    positions and motor forces (the robot's inverse dynamics), as the paper's trajectories are.

    The samples are ``t_k = k sample_time`` up to and including the end (at rest at the start pose).

    Raises
    ------
    ValueError
        ``sample_time`` does not divide every piece, or a sample leaves the workspace (the message names it).
    """
    if not (np.isfinite(sample_time) and sample_time > 0):
        raise ValueError(f"sample_time must be > 0 s, got {sample_time!r}")
    pieces = design.pieces()
    counts = [int(round(d / sample_time)) for _, d, _ in pieces]
    for (kind, d, _), n in zip(pieces, counts):
        if n < 1 or abs(n * sample_time - d) > 1e-9 * d:
            raise ValueError(f"sample_time {sample_time} s does not divide the {kind} of {d} s")
    n_all = sum(counts)
    t = sample_time * np.arange(n_all + 1)
    pose, vel, acc = (np.empty((n_all + 1, 6)) for _ in range(3))
    k0 = 0
    for (kind, d, what), n in zip(pieces, counts):
        tl = sample_time * np.arange(n + 1)   # the piece's own time, its end included (the next one's start)
        sl = slice(k0, k0 + n + 1)
        pose[sl], vel[sl], acc[sl] = what.evaluate(tl) if kind == "segment" else quintic_transfer(*what, d, tl)
        k0 += n
    problems = robot.workspace_violations(pose)
    if problems:
        raise ValueError(f"{name} leaves the workspace of robot {robot.params.name!r}: {problems[0]}")
    return Trajectory(name, float(pose[0, 2]), t, pose, vel, acc, robot.ik(pose), robot.inverse_dynamics(pose, vel, acc))
