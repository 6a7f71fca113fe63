"""The paper's algorithm for choosing the FANN parameters (section 3.2 of the 6-PGK paper), vectorised and on Dask.

General Algorithm:

* Step 0: the collection of initial weight sets (uniform in [-0.5, 0.5], weight set ``s`` of a
  network drawn from the seed ``[seed, s]``), ``SNR_thold`` and the parameter value sets;
* Step 1: start values ``n_h = 5``, ``n_Q = n_qp = 1``;
* Step 2: ``gamma_opt`` by the Evaluation Algorithm over the ``gamma`` values;
* Step 3: ``n_h,opt`` over the ``n_h`` values at ``gamma_opt``;
* Step 4: the pair ``(n_Q, n_qp)`` (``n_qp <= n_Q``) at ``gamma_opt, n_h,opt`` with Steps 4'', 6'', 7'';
* Step 5: the chosen parameters tested on the other trajectories.

Evaluation Algorithm, per parameter value and per initial weight set: 1' initialise, 2' run
the on-line estimation and identification algorithm (:func:`cosim.identification.fann.online_run`) and
compute the SNR of eq. (6) per motor force from the estimates made before each update, 3'
``SNR_med``, 4' (4'') count a success if ``SNR_med > SNR_thold``, 5' next weight set, 6' (6'')
success rates ``SR = counter / n_weight_sets * 100 %``, 7' (7'') choose the value with the
largest success rate. Ties (and the case of no success at all) are broken by the larger median
``SNR_med`` over the weight sets; a diverged run (NaN/inf or exploding weights) is a failure.

Step 5 runs, on each test trajectory and for every weight set, the on-line algorithm with the
chosen parameters twice: from fresh initial weights (the algorithm as in Steps 1'-3') and
continuing from the weights learnt on the training trajectory. Beside the on-line (one-step)
SNR it reports the free-run SNR of the network at the end of each run, simulated with frozen
weights over the same trajectory. Step 5 is done with both choices of the min-max scaling of
the network's channels (the operating envelope of all trajectories, the default, and the
training trajectory alone), because the test trajectories lie at other heights.

Execution: every step is split into tasks (groups of networks that share one time loop, see
:func:`cosim.identification.fann.online_run` and :func:`run_task`), whose time loops run in C
(:mod:`cosim.identification.study.engine`, the same arithmetic), run by
:class:`cosim.identification.study.runner.Runner` on a Dask distributed cluster (by default one inside this
process whose two threads run tasks side by side, or an existing scheduler address, whose workers must have
this package installed) or one by one in this process (``scheduler="sync"``). Each task's result is saved under ``<store>/tasks/<key>.npz``, keyed by a hash
of the data and the task, so an interrupted study resumes without recomputing finished tasks.
"""

from __future__ import annotations

import functools
import hashlib
import json
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from cosim.identification import fann
from cosim.identification.arx import ARX
from cosim.identification.metrics import snr as _snr
from cosim.identification.channels import fit_scaling
from cosim.identification.narx import NARX
from cosim.identification.study import engine
from cosim.identification.study.runner import Runner, TaskStore
from cosim.io.tables import read_npz_meta
from symbolic.conventions import N_LEGS, POSE_NAMES, POSE_UNITS
from symbolic.narx.regressors import RegressorSpec
from symbolic.narx.schema import MODEL_FORMAT, MODEL_VERSION, validate

__all__ = ["StudyConfig", "StudyData", "Sweep", "ActivationResult", "StudyResult", "run_study", "load_paper_data",
           "PAPER_GAMMAS", "quick_config", "chosen_narx", "run_task"]

#: gamma = 0.01, 0.05, 0.1, ..., 0.95, 0.98, 1 (section 3.3)
PAPER_GAMMAS = (0.01,) + tuple(round(0.05 * i, 2) for i in range(1, 20)) + (0.98, 1.0)
_ENGINE_VERSION = 4  # 4: the time loops in C (study/engine.py)


@dataclass(frozen=True)
class StudyConfig:
    """The sets and constants of Step 0 (defaults: the paper's).

    Attributes
    ----------
    activations : tuple of {"tanh", "rbf"}
    n_weight_sets : int
        Number of initial weight sets (20).
    snr_threshold_db : float
        ``SNR_thold`` (44.5 dB).
    gammas : tuple of float
        Learning rates of Step 2.
    hidden_values : tuple of int
        ``n_h`` values of Step 3, from ``n_h,start = 5``.
    max_lag : int
        Step 4 takes ``n_Q = 1 .. max_lag`` and ``n_qp = 1 .. n_Q``.
    start_hidden, start_lags : int, (int, int)
        Step 1 start values ``n_h``, ``(n_Q, n_qp)``.
    seed : int
        Base seed of the initial weight sets.
    divergence_limit : float
        Weight magnitude counted as divergence.
    chunks : int
        Tasks per step (parallelism).
    scaling : {"training", "envelope"}
        Where the min-max scaling of the network's channels comes from: the training trajectory
        alone (the default: the scaling sees no test data), or the operating envelope (all
        trajectories of the study, the test ones included; the toolkit's earlier default, kept to
        reproduce those results). Step 5 is also run with the other choice and reported beside.
    """

    activations: tuple = ("tanh", "rbf")
    n_weight_sets: int = 20
    snr_threshold_db: float = 44.5
    gammas: tuple = PAPER_GAMMAS
    hidden_values: tuple = (5, 6, 7, 8, 9, 10)
    max_lag: int = 5
    start_hidden: int = 5
    start_lags: tuple = (1, 1)
    seed: int = 0
    divergence_limit: float = 1e6
    chunks: int = 2
    scaling: str = "training"

    def __post_init__(self):
        for a in self.activations:
            if a not in fann.ACTIVATIONS:
                raise ValueError(f"activations must be among {fann.ACTIVATIONS}, got {a!r}")
        if self.n_weight_sets < 1:
            raise ValueError(f"n_weight_sets must be >= 1, got {self.n_weight_sets}")
        if not self.gammas or min(self.gammas) <= 0:
            raise ValueError(f"gammas must be a non-empty set of positive learning rates, got {self.gammas}")
        if not self.hidden_values or min(self.hidden_values) < 1:
            raise ValueError(f"hidden_values must be a non-empty set of ints >= 1, got {self.hidden_values}")
        if self.max_lag < 1:
            raise ValueError(f"max_lag must be >= 1, got {self.max_lag}")
        n_q, n_qp = self.start_lags
        if not 1 <= n_qp <= n_q:
            raise ValueError(f"start_lags (n_Q, n_qp) need 1 <= n_qp <= n_Q, got {self.start_lags}")
        if self.chunks < 1:
            raise ValueError(f"chunks must be >= 1, got {self.chunks}")
        if self.scaling not in ("envelope", "training"):
            raise ValueError(f"scaling must be 'envelope' or 'training', got {self.scaling!r}")

    @property
    def lag_pairs(self) -> list[tuple[int, int]]:
        """``(n_Q, n_qp)`` of Step 4, row by row as in Tables 1-2."""
        return [(nq, nqp) for nq in range(1, self.max_lag + 1) for nqp in range(1, nq + 1)]


def quick_config() -> StudyConfig:
    """A small configuration (seconds) for smoke tests and ``cosim study --quick``."""
    return StudyConfig(n_weight_sets=4, gammas=(0.05, 0.1, 0.25, 0.5), hidden_values=(5, 7), max_lag=2)


@dataclass(frozen=True)
class StudyData:
    """Trajectories for the study: platform poses (inputs) and motor forces (outputs).

    Attributes
    ----------
    names : tuple of str
    poses : ndarray, shape (n_traj, N, n_in)
        ``q_p = [X, Y, Z, psi, phi, theta]`` [m, rad].
    forces : ndarray, shape (n_traj, N, n_out)
        ``Qm_1 .. Qm_6`` [N].
    training_index : int
        The trajectory of Steps 1-4; the others are the Step 5 tests.
    input_names, output_names : tuple of str
    """

    names: tuple
    poses: np.ndarray
    forces: np.ndarray
    training_index: int
    input_names: tuple = POSE_NAMES
    output_names: tuple = tuple(f"Qm_{i + 1}" for i in range(N_LEGS))
    robot: str = ""  # the robot the trajectories belong to, as reports name it (not part of the fingerprint)

    def __post_init__(self):
        P, Q = np.asarray(self.poses), np.asarray(self.forces)
        if P.ndim != 3 or Q.ndim != 3 or P.shape[:2] != Q.shape[:2]:
            raise ValueError(f"poses and forces must have shapes (n_traj, N, n), got {P.shape} and {Q.shape}")
        if len(self.names) != P.shape[0]:
            raise ValueError(f"names must name the {P.shape[0]} trajectories, got {len(self.names)}")
        if not 0 <= self.training_index < P.shape[0]:
            raise ValueError(f"training_index must be in [0, {P.shape[0] - 1}], got {self.training_index}")
        for arr, what in ((P, "poses"), (Q, "forces")):
            if not np.isfinite(arr).all():
                raise ValueError(f"{what} contain NaN or inf")

    def fingerprint(self) -> str:
        """Hash of the arrays, part of every task key."""
        h = hashlib.sha1()
        for a in (self.poses, self.forces):
            h.update(np.ascontiguousarray(a, dtype=float).tobytes())
        h.update(str(self.training_index).encode())
        return h.hexdigest()[:16]


def load_paper_data(path=None) -> StudyData:
    """The six shipped trajectories: from ``trajectories.npz`` (``cosim model trajectories``) or computed.

    Parameters
    ----------
    path : path-like, optional
        An NPZ with stacked ``pose (6, N, 6)`` and ``Qm (6, N, 6)``; if omitted, the
        trajectories are computed from ``symbolic.pgk6.Robot.default()``.
    """
    from symbolic.pgk6.trajectories import TRAINING_INDEX

    if path is not None:
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"trajectory file not found: {path}")
        with np.load(path, allow_pickle=False) as z:
            missing = [k for k in ("pose", "Qm") if k not in z.files]
            if missing:
                raise ValueError(f"{path} lacks the stacked arrays {missing}")
            P, Q = z["pose"], z["Qm"]
        names = tuple(f"trajectory_{k + 1}" for k in range(P.shape[0]))
        robot = read_npz_meta(path).get("robot", f"not recorded in {path.name}")
    else:
        from symbolic.pgk6 import Robot
        from symbolic.pgk6.trajectories import paper_trajectories

        default = Robot.default()
        trajs = paper_trajectories(default)
        P = np.stack([t.pose for t in trajs])
        Q = np.stack([t.Qm for t in trajs])
        names = tuple(t.name for t in trajs)
        robot = default.params.label
    return StudyData(names, P, Q, min(TRAINING_INDEX, P.shape[0] - 1), robot=robot)


# ---------------------------------------------------------------------------------------- tasks
def _spec(n_q: int, n_qp: int, n_in: int, n_out: int) -> RegressorSpec:
    return RegressorSpec.create(n_in, n_out, n_qp, n_q, 1)


def _scaling(data: StudyData, mode: str = "training"):
    """Min-max scaling ``(u_offset, u_scale, y_offset, y_scale)`` from the training trajectory or all of them."""
    if mode == "training":
        P, Q = data.poses[data.training_index], data.forces[data.training_index]
    else:
        P, Q = data.poses.reshape(-1, data.poses.shape[2]), data.forces.reshape(-1, data.forces.shape[2])
    uo, us = fit_scaling(P, "minmax")
    yo, ys = fit_scaling(Q, "minmax")
    return uo, us, yo, ys


def run_task(task: dict, poses: np.ndarray, forces: np.ndarray, scaling) -> dict:
    """Run one group of networks in one time loop (:func:`cosim.identification.fann.online_run`): the task function.

    ``task`` holds ``activation``, ``configs`` (list of ``[gamma, n_h, n_Q, n_qp]``), ``seeds``
    (weight-set indices), ``seed``, ``limit`` and ``trajectory``: an index into ``poses``, or a
    list of indices (one network group per entry, all on one loop). Optional: ``continue`` (a
    list of bools, one per trajectory entry: start from ``init`` instead of fresh weights),
    ``init`` (stacked weights ``(S, ...)`` of one config to continue from) and
    ``keep_weights``.

    Returns ``snr`` of the on-line estimates and ``freerun_snr`` of the final networks, each
    (n_cfg, S, n_out) for one trajectory or (n_traj, n_cfg, S, n_out) for a list, in dB; with
    ``keep_weights`` also the final weights (single trajectory and config).
    """
    uo, us, yo, ys = scaling
    act = task["activation"]
    configs = [tuple(c) for c in task["configs"]]
    seeds = list(task["seeds"])
    S, C = len(seeds), len(configs)
    many = isinstance(task["trajectory"], (list, tuple))
    trajs = [int(j) for j in (task["trajectory"] if many else [task["trajectory"]])]
    G = len(trajs)
    init = task.get("init")
    cont = list(task.get("continue", [init is not None] * G))
    n_in, n_out = poses.shape[2], forces.shape[2]
    big_q = max(c[2] for c in configs)
    big_qp = max(c[3] for c in configs)
    sup = _spec(big_q, big_qp, n_in, n_out)
    k0_min = min(max(c[2], c[3]) for c in configs)
    pad = sup.max_lag - k0_min
    Xs, Ts, Y0s = [], [], []
    for j in trajs:
        Us, Ys = (poses[j] - uo) / us, (forces[j] - yo) / ys
        Usp = np.vstack([np.zeros((pad, n_in)), Us])
        Ysp = np.vstack([np.zeros((pad, n_out)), Ys])
        X, T = sup.build(Usp, Ysp)  # row r <-> sample k = k0_min + r
        Xs.append(X)
        Ts.append(T)
        Y0s.append(Ysp[: sup.max_lag])
    col_index = {("u",) + c: i for i, c in enumerate(sup.input_columns)}
    col_index.update({("y",) + c: len(sup.input_columns) + i for i, c in enumerate(sup.output_columns)})
    n_hmax = max(c[1] for c in configs)
    B = G * C * S
    W1 = np.zeros((B, n_hmax, sup.n_features))
    b1 = np.zeros((B, n_hmax))
    W2 = np.zeros((B, n_out, n_hmax))
    b2 = np.zeros((B, n_out))
    hmask = np.zeros((B, n_hmax))
    imask = np.zeros((B, sup.n_features))
    start = np.zeros(B, dtype=int)
    gam = np.zeros(B)
    groups = np.repeat(np.arange(G), C * S)
    for ci, (g, n_h, n_q, n_qp) in enumerate(configs):
        spec = _spec(n_q, n_qp, n_in, n_out)
        cols = np.array([col_index[("u",) + c] for c in spec.input_columns]
                        + [col_index[("y",) + c] for c in spec.output_columns], dtype=int)
        fresh = _initial_weights(spec.n_features, n_h, n_out, int(task["seed"]), tuple(int(s) for s in seeds))
        for gi in range(G):
            rows = slice((gi * C + ci) * S, (gi * C + ci + 1) * S)  # the S weight sets of this config and group
            w = {k: np.asarray(init[k]) for k in ("W1", "b1", "W2", "b2")} if cont[gi] else fresh
            W1[rows, :n_h, cols] = w["W1"]
            b1[rows, :n_h] = w["b1"]
            W2[rows, :, :n_h] = w["W2"]
            b2[rows] = w["b2"]
            hmask[rows, :n_h] = 1.0
            imask[rows, cols] = 1.0
            start[rows] = spec.max_lag - k0_min
            gam[rows] = g
    if G == 1:
        X, T, Y0, grp = Xs[0], Ts[0], Y0s[0], None
    else:
        X, T, Y0, grp = np.stack(Xs), np.stack(Ts), np.stack(Y0s), groups
    st_arg = start if start.any() else None
    res = engine.online_run({"W1": W1, "b1": b1, "W2": W2, "b2": b2}, X, T, gam, act, hidden_mask=hmask,
                            input_mask=imask, start=st_arg, limit=float(task["limit"]), groups=grp)
    # eq. (6) in newtons: the errors scale with the output scale, the signal is the raw force
    signal = {key: np.sum(forces[trajs[key[0]]][k0_min + key[1]:] ** 2, axis=0)
              for key in set(zip(groups.tolist(), start.tolist()))}
    num = np.array([signal[gb, sb] for gb, sb in zip(groups.tolist(), start.tolist())])
    with np.errstate(divide="ignore", invalid="ignore"):
        snr = 10.0 * np.log10(num / (res.sq_error * ys**2))
    snr[res.diverged] = np.nan
    # free-run of the final networks on the same trajectory, with frozen weights, in one loop
    n_uc = len(sup.input_columns)
    Yh = engine.freerun_batch(res.weights, X[..., :n_uc], Y0, sup.output_columns, act, hidden_mask=hmask,
                              start=st_arg, Y_rest=T if st_arg is not None else None, groups=grp)
    fr = np.full((B, n_out), np.nan)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        for b in range(B):
            st = start[b]
            Tb = T if G == 1 else T[groups[b]]
            err = ((Yh[b, st:] - Tb[st:]) ** 2).sum(axis=0) * ys**2
            fr[b] = 10.0 * np.log10(num[b] / err)
    fr[res.diverged] = np.nan
    shape = (G, C, S, n_out) if many else (C, S, n_out)
    out = {"snr": snr.reshape(shape), "freerun_snr": fr.reshape(shape)}
    if task.get("keep_weights"):
        n_h = configs[0][1]
        out.update({k: v for k, v in res.weights.items()})
        out["W1"] = out["W1"][:, :n_h]
        out["b1"] = out["b1"][:, :n_h]
        out["W2"] = out["W2"][:, :, :n_h]
    return out


@functools.lru_cache(maxsize=256)
def _initial_weights(n_x: int, n_h: int, n_y: int, seed: int, sets: tuple) -> dict:
    """The initial weights of Step 0 for the weight sets ``sets``, stacked ``(S, ...)`` (read-only, cached: every
    step draws the same sets for every parameter value of a network size)."""
    ws = [fann.init_weights(n_x, n_h, n_y, [seed, s]) for s in sets]
    out = {k: np.stack([w[k] for w in ws]) for k in ("W1", "b1", "W2", "b2")}
    for v in out.values():
        v.flags.writeable = False
    return out


def _warm_up() -> None:
    """Run a tiny task on a fresh worker, so that its first real task does not pay for imports and set-up."""
    rng = np.random.default_rng(0)
    P, Q = rng.uniform(-1, 1, (1, 60, 6)), rng.uniform(1, 2, (1, 60, 6))
    sc = (np.zeros(6), np.ones(6), np.zeros(6), np.ones(6))
    for act in fann.ACTIVATIONS:
        run_task({"activation": act, "configs": [[0.1, 3, 2, 1], [0.1, 2, 1, 1]], "seeds": [0, 1], "seed": 0,
                  "limit": 1e6, "trajectory": 0}, P, Q, sc)


def _task_key(task: dict, scaling, *, fingerprint: str) -> str:
    """The identity of a task in the store: the task (initial weights by hash), the scaling, the data, the engine."""
    t = {k: v for k, v in task.items() if k != "init"}
    hs = hashlib.sha1()
    for a in scaling:
        hs.update(np.ascontiguousarray(a, dtype=float).tobytes())
    t["scaling"] = hs.hexdigest()
    if task.get("init") is not None:
        h = hashlib.sha1()
        for k in ("W1", "b1", "W2", "b2"):
            h.update(np.ascontiguousarray(task["init"][k], dtype=float).tobytes())
        t["init"] = h.hexdigest()
    blob = json.dumps({"task": t, "data": fingerprint, "engine": _ENGINE_VERSION}, sort_keys=True, default=str)
    return hashlib.sha1(blob.encode()).hexdigest()[:20]


# ---------------------------------------------------------------------------------------- results
@dataclass
class Sweep:
    """One run of the Evaluation Algorithm.

    Attributes
    ----------
    parameter : str
        ``"gamma"``, ``"n_h"`` or ``"(n_Q, n_qp)"``.
    values : list
    snr : ndarray, shape (n_values, n_weight_sets, n_out)
        SNR of eq. (6) per motor force of the on-line estimates [dB] (NaN: diverged).
    freerun_snr : ndarray, same shape
        SNR of the final network simulated in free run with frozen weights [dB].
    threshold_db : float
    fixed : dict
        The parameters held constant.
    """

    parameter: str
    values: list
    snr: np.ndarray
    freerun_snr: np.ndarray
    threshold_db: float
    fixed: dict = field(default_factory=dict)

    @property
    def snr_med(self) -> np.ndarray:
        """``SNR_med`` per value and weight set (Step 3')."""
        return self.snr.mean(axis=2)

    @property
    def success_rate(self) -> np.ndarray:
        """``SR_i = counter_i / n_weight_sets * 100 [%]`` (Steps 4'-6'); NaN counts as failure."""
        with np.errstate(invalid="ignore"):
            return 100.0 * np.mean(self.snr_med > self.threshold_db, axis=1)

    @property
    def median_snr_med(self) -> np.ndarray:
        """Median over the weight sets of ``SNR_med`` (diverged runs count as -inf)."""
        return np.median(np.nan_to_num(self.snr_med, nan=-np.inf), axis=1)

    @property
    def best(self) -> int:
        """Index chosen by Step 7' / 7'': largest success rate, ties by the larger median ``SNR_med``."""
        order = np.lexsort((-self.median_snr_med, -self.success_rate))
        return int(order[0])

    def to_dict(self) -> dict:
        return {"parameter": self.parameter, "values": [list(v) if isinstance(v, tuple) else v for v in self.values],
                "success_rate": self.success_rate.tolist(), "median_snr_med_db": self.median_snr_med.tolist(),
                "best": self.values[self.best] if not isinstance(self.values[self.best], tuple)
                else list(self.values[self.best]), "fixed": self.fixed}


@dataclass
class ActivationResult:
    """Steps 2-5 for one hidden-layer type.

    ``step5`` maps each test trajectory name to a dict of arrays (n_weight_sets, n_out) in dB:
    ``online_fresh``, ``freerun_fresh`` (run from fresh initial weights), ``online_continued``,
    ``freerun_continued`` (run continuing from the weights learnt on the training trajectory).
    ``chosen_set`` is the weight set with the best training ``SNR_med`` at the chosen parameters;
    ``chosen_model`` its trained network as a :class:`cosim.identification.narx.NARX` dict. ``step5_other`` and
    ``training_snr_other`` are Step 5 repeated with the other scaling choice of the configuration.
    """

    activation: str
    gamma: Sweep
    hidden: Sweep
    lags: Sweep
    chosen: dict
    training_snr: np.ndarray
    training_freerun_snr: np.ndarray
    step5: dict
    chosen_set: int
    chosen_model: dict
    step5_other: dict = field(default_factory=dict)
    training_snr_other: np.ndarray | None = None


@dataclass
class StudyResult:
    """The whole study: per activation, the baselines, the configuration and timings [s]."""

    config: StudyConfig
    data_names: tuple
    training_name: str
    results: dict
    baselines: dict
    timings: dict
    tasks_computed: int
    tasks_reused: int
    data: StudyData | None = field(default=None, repr=False)

    def summary(self) -> dict:
        """JSON-ready summary (success rates, choices, Step 5 medians)."""
        out = {"config": {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(self.config).items()},
               "robot": self.data.robot if self.data is not None else "",
               "training_trajectory": self.training_name, "timings_s": self.timings,
               "tasks_computed": self.tasks_computed, "tasks_reused": self.tasks_reused, "activations": {}}
        for act, r in self.results.items():
            s5 = {name: {k: float(np.nanmedian(v.mean(axis=1))) if np.isfinite(v).any() else None
                         for k, v in d.items()} for name, d in r.step5.items()}
            out["activations"][act] = {
                "gamma": r.gamma.to_dict(), "n_h": r.hidden.to_dict(), "lags": r.lags.to_dict(), "chosen": r.chosen,
                "chosen_set": r.chosen_set,
                "chosen_training_snr_med_db": float(np.mean(r.training_snr[r.chosen_set])),
                "step5_median_snr_med_db": s5,
                "step5_chosen_set_snr_med_db": {name: {k: float(np.mean(v[r.chosen_set])) for k, v in d.items()}
                                                for name, d in r.step5.items()},
                "step5_other_scaling_median_snr_med_db": {
                    name: {k: float(np.nanmedian(v.mean(axis=1))) if np.isfinite(v).any() else None
                           for k, v in d.items()} for name, d in r.step5_other.items()},
            }
        out["baselines"] = self.baselines
        return out


def _chunks(items: list, n: int) -> list[list]:
    n = max(1, min(n, len(items)))
    return [list(a) for a in np.array_split(np.arange(len(items)), n) if len(a)]


def _sweep_tasks(cfg, act, configs, trajectory):
    seeds = list(range(cfg.n_weight_sets))
    return [{"activation": act, "configs": [list(configs[i]) for i in idx], "seeds": seeds, "seed": cfg.seed,
             "limit": cfg.divergence_limit, "trajectory": trajectory} for idx in _chunks(configs, cfg.chunks)]


def _run_sweeps(runner, cfg, data, specs: dict, label: str) -> dict:
    """Run one step for every activation at once (their tasks interleave on the cluster).

    ``specs`` maps activation -> (configs, values, parameter, fixed); returns activation -> Sweep.
    """
    tasks, owner = [], []
    for act, (configs, _, _, _) in specs.items():
        t = _sweep_tasks(cfg, act, configs, data.training_index)
        tasks += t
        owner += [act] * len(t)
    res = runner.run(tasks, label)
    out = {}
    for act, (configs, values, parameter, fixed) in specs.items():
        mine = [r for r, o in zip(res, owner) if o == act]
        snr = np.concatenate([r["snr"] for r in mine])
        fr = np.concatenate([r["freerun_snr"] for r in mine])
        out[act] = Sweep(parameter, list(values), snr, fr, cfg.snr_threshold_db, dict(fixed))
    return out


def _step5(runner, config, data, acts, chosen, scaling, label):
    """Step 5 for every activation with one scaling: train on the training trajectory, then test.

    Returns ``(step5, trained)``: per activation, the per-test-trajectory arrays (see
    :class:`ActivationResult`) and the training task's result (with the final weights).
    """
    seeds = list(range(config.n_weight_sets))
    base = {a: {"activation": a, "configs": [[chosen[a][k] for k in ("gamma", "n_h", "n_Q", "n_qp")]],
                "seeds": seeds, "seed": config.seed, "limit": config.divergence_limit} for a in acts}
    trained = runner.run([dict(base[a], trajectory=data.training_index, keep_weights=True) for a in acts],
                         f"{label}: training", scaling=scaling)
    trained = dict(zip(acts, trained))
    tests = [j for j in range(len(data.names)) if j != data.training_index]
    tasks, owner = [], []
    for a in acts:
        init = {k: trained[a][k] for k in ("W1", "b1", "W2", "b2")}
        # all test trajectories, fresh and continued, of one activation share a loop; split in chunks
        entries = [(j, how) for j in tests for how in (False, True)]
        for idx in _chunks(entries, config.chunks):
            part = [entries[i] for i in idx]
            tasks.append(dict(base[a], trajectory=[j for j, _ in part], init=init,
                              **{"continue": [c for _, c in part]}))
            owner.append((a, part))
    out = {}
    for (a, part), res in zip(owner, runner.run(tasks, f"{label}: tests", scaling=scaling)):
        for n, (j, c) in enumerate(part):
            out[(a, j, "continued" if c else "fresh")] = {"online": res["snr"][n][0],
                                                          "freerun": res["freerun_snr"][n][0]}
    step5 = {a: {data.names[j]: {f"{m}_{how}": out[(a, j, how)][m] for how in ("fresh", "continued")
                                 for m in ("online", "freerun")} for j in tests} for a in acts}
    return step5, trained


def run_study(data: StudyData, config: StudyConfig = StudyConfig(), *, scheduler="local", store=None,
              progress: bool = True) -> StudyResult:
    """Run the General Algorithm (Steps 0-5) for every activation of ``config``.

    Parameters
    ----------
    data : StudyData
    config : StudyConfig
    scheduler : {"local", "sync"} or str
        ``"local"`` starts a Dask cluster in this process (two threads); ``"sync"`` runs the tasks one by
        one in this process; any other string is the address of a running scheduler (``tcp://host:port``).
    store : path-like, optional
        Folder for the per-task results (``<store>/tasks``), which makes the study resumable.
    progress : bool
        Show tqdm progress bars.
    """
    t_start = time.perf_counter()
    timings = {}
    acts = list(config.activations)
    nh0 = config.start_hidden
    nq0, nqp0 = config.start_lags
    key = functools.partial(_task_key, fingerprint=data.fingerprint())
    with Runner(run_task, (data.poses, data.forces), _scaling(data, config.scaling), key, scheduler=scheduler,
                store=None if store is None else TaskStore(store), progress=progress, warm_up=_warm_up) as runner:
        t0 = time.perf_counter()
        # Step 2: gamma
        g = _run_sweeps(runner, config, data, {a: ([(gm, nh0, nq0, nqp0) for gm in config.gammas], config.gammas,
                                               "gamma", {"n_h": nh0, "n_Q": nq0, "n_qp": nqp0}) for a in acts},
                        "step 2 (gamma)")
        g_opt = {a: float(config.gammas[g[a].best]) for a in acts}
        # Step 3: n_h
        h = _run_sweeps(runner, config, data, {a: ([(g_opt[a], nh, nq0, nqp0) for nh in config.hidden_values],
                                               config.hidden_values, "n_h",
                                               {"gamma": g_opt[a], "n_Q": nq0, "n_qp": nqp0}) for a in acts},
                        "step 3 (n_h)")
        nh_opt = {a: int(config.hidden_values[h[a].best]) for a in acts}
        # Step 4: (n_Q, n_qp) with Steps 4'', 6'', 7''
        pairs = config.lag_pairs
        lg = _run_sweeps(runner, config, data, {a: ([(g_opt[a], nh_opt[a], nq, nqp) for nq, nqp in pairs], pairs,
                                                "(n_Q, n_qp)", {"gamma": g_opt[a], "n_h": nh_opt[a]}) for a in acts},
                         "step 4 (n_Q, n_qp)")
        chosen = {a: {"gamma": g_opt[a], "n_h": nh_opt[a], "n_Q": int(pairs[lg[a].best][0]),
                      "n_qp": int(pairs[lg[a].best][1])} for a in acts}
        timings["steps 2-4"] = time.perf_counter() - t0
        # Step 5: the chosen parameters on the other trajectories (and the same with the other scaling)
        t0 = time.perf_counter()
        other = "training" if config.scaling == "envelope" else "envelope"
        step5, trained = {}, {}
        for mode in (config.scaling, other):
            step5[mode], trained[mode] = _step5(runner, config, data, acts, chosen, _scaling(data, mode),
                                                f"step 5 ({mode} scaling)")
        timings["step 5"] = time.perf_counter() - t0
        computed, reused = runner.computed, runner.reused
        timings["startup"] = runner.connect_time  # cluster start, included in the step that needed it first
    results = {}
    main = config.scaling
    for a in acts:
        tr = trained[main][a]
        tr_snr = tr["snr"][0]
        cs = int(np.argmax(np.nan_to_num(tr_snr.mean(axis=1), nan=-np.inf)))
        w = {k: tr[k][cs] for k in ("W1", "b1", "W2", "b2")}
        results[a] = ActivationResult(a, g[a], h[a], lg[a], chosen[a], tr_snr, tr["freerun_snr"][0], step5[main][a],
                                      cs, _chosen_model(data, a, chosen[a], w, tr_snr[cs], _scaling(data, main)),
                                      step5_other=step5[other][a],
                                      training_snr_other=trained[other][a]["snr"][0])
    t0 = time.perf_counter()
    baselines = _baselines(data, results)
    timings["baselines"] = time.perf_counter() - t0
    timings["total"] = time.perf_counter() - t_start
    return StudyResult(config, tuple(data.names), data.names[data.training_index], results, baselines, timings,
                       computed, reused, data)


def _chosen_model(data, act, chosen, w, snr, scaling) -> dict:
    uo, us, yo, ys = scaling
    spec = _spec(chosen["n_Q"], chosen["n_qp"], data.poses.shape[2], data.forces.shape[2])
    model = {
        "format": MODEL_FORMAT, "version": MODEL_VERSION, "activation": act,
        "input_lags": list(spec.input_lags), "input_delay": list(spec.input_delay),
        "output_lags": list(spec.output_lags),
        "input_names": list(data.input_names), "output_names": list(data.output_names),
        "input_units": list(POSE_UNITS) if spec.n_inputs == len(POSE_UNITS) else [""] * spec.n_inputs,
        "output_units": ["N"] * spec.n_outputs,
        "input_offset": uo, "input_scale": us, "output_offset": yo, "output_scale": ys,
        **{k: np.asarray(v) for k, v in w.items()},
        "hyperparameters": {"hidden": chosen["n_h"], "activation": act, "method": "online",
                            "learning_rate": chosen["gamma"]},
        "training": {"diverged": False, "snr_db": [float(v) for v in snr], "snr_med_db": float(np.mean(snr)),
                     "loss_curve": []},
    }
    validate(model)
    return model


def _baselines(data: StudyData, results: dict) -> dict:
    """Linear ARX (least squares) and the persistence predictor ``Qm(k) = Qm(k-1)`` on every trajectory.

    The ARX models use the chosen lags, (1, 1), and (n_Q, n_qp) = (0, 3): a linear model of the
    forces from three past poses only, which runs on its own (its free-run equals its one-step).
    """
    i = data.training_index
    out = {}
    lag_sets = sorted({(r.chosen["n_Q"], r.chosen["n_qp"]) for r in results.values()} | {(1, 1), (0, 3)})
    for nq, nqp in lag_sets:
        arx = ARX(nqp, nq).fit(data.poses[i], data.forces[i])
        rows = {}
        for j, name in enumerate(data.names):
            s = arx.score(data.poses[j], data.forces[j])
            rows[name] = {"one_step": s["one_step"].snr_med_db, "free_run": s["free_run"].snr_med_db}
        out[f"ARX n_Q={nq} n_qp={nqp}"] = rows
    out["persistence Qm(k)=Qm(k-1)"] = {
        name: {"one_step": float(np.mean(_snr(data.forces[j][1:], data.forces[j][:-1]))), "free_run": None}
        for j, name in enumerate(data.names)
    }
    return out


def chosen_narx(result: ActivationResult) -> NARX:
    """The chosen network of a study as a fitted :class:`cosim.identification.narx.NARX`."""
    return NARX.from_dict(result.chosen_model)
