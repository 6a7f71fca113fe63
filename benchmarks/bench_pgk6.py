"""Benchmark: 6-PGK inverse and forward dynamics, Newton-Euler against Lagrange, measured in one run.

    python benchmarks/bench_pgk6.py [--n 200000] [--loop 20000] [--repeat 7]

The baseline of every ratio is a *naive* CasADi SX Lagrange model of the same robot: the Lagrange
derivation of :func:`symbolic.pgk6.lagrange.lagrange_functions` built with ``cse=False``, generated
as C and timed in a C loop (its per-sample driver) in the same run. Tables:

1. operation counts (``n_instructions`` / ``n_nodes``) of each formulation;
2. µs per evaluation in a C loop: each Function's generated C (:func:`fmus.codegen.generate_c`)
   plus a small C timing loop around its per-sample driver ``<f>_batch`` and, for Newton-Euler, its
   lane kernel ``<f>_lanes`` (SIMD across samples), compiled by :func:`fmus.codegen.compile_shared`
   for the two build targets: ``portable`` (the project flags of the FMU binaries, baseline ISA) and
   ``native`` (the flags of the Robot's in-process library). Each timing is one C loop over
   ``--loop`` distinct samples; all builds and targets take turns, ``--repeat`` rounds, and the table
   gives the median. Build products go to the cache (``$PGK_COSIM_CACHE``/bench). For information,
   a textbook Lagrange form (``M q_ddot + C + G`` with ``ca.jacobian``, no CSE) is timed beside the
   baseline;
3. µs per evaluation through :class:`symbolic.pgk6.Robot` on ``(N, 6)`` arrays (the Robot's own
   compiled build: native target, lane kernel), the same batch split over a thread pool (the C
   runs without the GIL), the Robot's evaluator called directly (the difference is the Robot's
   per-sample overhead: input validation, output allocation, the finiteness check), the
   single-sample Python call, CasADi's interpreter and a vectorised numpy Newton-Euler, each
   against the baseline's C loop for both targets, timed in turns;
4. the agreement of Newton-Euler with Lagrange and numpy over the batch, and the targets of issue
   #11: batch inverse dynamics <= 0.25x the naive Lagrange; one forward-dynamics evaluation <= 0.5 µs.
"""

from __future__ import annotations

import argparse
import ctypes
import hashlib
import os
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import casadi as ca
import numpy as np

from fmus.codegen import cache_dir, c_compiler, compile_shared, generate_c, target_flags
from symbolic.pgk6 import Robot
from symbolic.pgk6.dynamics import dynamics_functions
from symbolic.pgk6.lagrange import energies, lagrange_functions

_TARGETS = {"portable": "portable target (project flags, FMU binaries)",
            "native": "native target (Robot's in-process library)"}
_BASELINE = "naive Lagrange (no CSE): baseline"
_TEXTBOOK = "textbook Lagrange (no CSE), information"


def _rot(angles):
    psi, phi, th = angles[:, 0], angles[:, 1], angles[:, 2]
    c, s = np.cos, np.sin
    R = np.empty((angles.shape[0], 3, 3))
    R[:, 0, 0] = c(psi) * c(th)
    R[:, 0, 1] = c(psi) * s(th) * s(phi) - s(psi) * c(phi)
    R[:, 0, 2] = c(psi) * s(th) * c(phi) + s(psi) * s(phi)
    R[:, 1, 0] = s(psi) * c(th)
    R[:, 1, 1] = s(psi) * s(th) * s(phi) + c(psi) * c(phi)
    R[:, 1, 2] = s(psi) * s(th) * c(phi) - c(psi) * s(phi)
    R[:, 2, 0] = -s(th)
    R[:, 2, 1] = c(th) * s(phi)
    R[:, 2, 2] = c(th) * c(phi)
    return R


def numpy_inverse_dynamics(p, pose, vel, acc):
    """Vectorised Newton-Euler inverse dynamics (massless rods, COM at the origin offset allowed)."""
    psi, th = pose[:, 3], pose[:, 5]
    dpsi, dphi, dth = vel[:, 3], vel[:, 4], vel[:, 5]
    c, s = np.cos, np.sin
    omega = np.stack([-s(psi) * dth + c(psi) * c(th) * dphi,
                      c(psi) * dth + s(psi) * c(th) * dphi,
                      dpsi - s(th) * dphi], axis=1)
    ddpsi, ddphi, ddth = acc[:, 3], acc[:, 4], acc[:, 5]
    omega_dot = np.stack([
        -s(psi) * ddth + c(psi) * c(th) * ddphi - c(psi) * dpsi * dth - (s(psi) * c(th) * dpsi + c(psi) * s(th) * dth) * dphi,
        c(psi) * ddth + s(psi) * c(th) * ddphi - s(psi) * dpsi * dth + (c(psi) * c(th) * dpsi - s(psi) * s(th) * dth) * dphi,
        ddpsi - s(th) * ddphi - c(th) * dth * dphi], axis=1)
    R = _rot(pose[:, 3:])
    rho = np.einsum("nij,kj->nki", R, p.platform_points)                        # R p_i, (n, 6, 3)
    P = pose[:, None, :3] + rho
    d = P - p.base_points
    b = np.einsum("nki,ki->nk", d, p.rail_directions)
    cc = np.einsum("nki,nki->nk", d, d) - p.rod_lengths**2
    q = b - np.sqrt(b * b - cc)
    w = d - q[..., None] * p.rail_directions                                   # rod vectors S -> P
    wu = np.einsum("nki,ki->nk", w, p.rail_directions)
    P_dot = vel[:, None, :3] + np.cross(omega[:, None, :], rho)
    q_dot = np.einsum("nki,nki->nk", w, P_dot) / wu
    rel = P_dot - q_dot[..., None] * p.rail_directions
    P_ddot = acc[:, None, :3] + np.cross(omega_dot[:, None, :], rho) + np.cross(omega[:, None, :], np.cross(omega[:, None, :], rho))
    q_ddot = (np.einsum("nki,nki->nk", rel, rel) + np.einsum("nki,nki->nk", w, P_ddot)) / wu
    com = np.einsum("nij,j->ni", R, p.platform_com)
    a_G = acc[:, :3] + np.cross(omega_dot, com) + np.cross(omega, np.cross(omega, com))
    I = np.einsum("nij,jk,nlk->nil", R, p.platform_inertia, R)
    force = p.total_mass * (a_G + np.array([0.0, 0.0, p.gravity]))
    torque = np.einsum("nij,nj->ni", I, omega_dot) + np.cross(omega, np.einsum("nij,nj->ni", I, omega))
    unit = w / p.rod_lengths[:, None]
    A = np.concatenate([unit.transpose(0, 2, 1), np.cross(rho - com[:, None, :], unit).transpose(0, 2, 1)], axis=1)
    f = np.linalg.solve(A, np.concatenate([force, torque], axis=1)[..., None])[..., 0]
    return p.slider_masses * (q_ddot + p.gravity * p.rail_directions[:, 2]) + f * np.einsum(
        "nki,ki->nk", unit, p.rail_directions)


def _median_time(fn, repeat):
    ts = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts))


_TIMER_C = """
/* ---- C timing loop (benchmarks/bench_pgk6.py) ---- */
#include <time.h>
PGK_EXPORT double bench_time_{entry}(long n, const casadi_real** args, const long* strides, casadi_real** res) {{
  struct timespec t0, t1;
  clock_gettime(CLOCK_MONOTONIC, &t0);
  {entry}(n, args, strides, res);
  clock_gettime(CLOCK_MONOTONIC, &t1);
  return (double)(t1.tv_sec - t0.tv_sec) + 1e-9 * (double)(t1.tv_nsec - t0.tv_nsec);
}}
"""


class _CLoop:
    """Functions compiled into one library for ``target``, with a C timing loop around each entry point
    (``<f>_batch``, and ``<f>_lanes`` with ``lanes``), in seconds per evaluation."""

    def __init__(self, functions: dict[str, ca.Function], label: str, target: str = "portable", lanes: bool = False):
        folder = cache_dir() / "bench"
        folder.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory() as tmp:
            source = generate_c(list(functions.values()), label, Path(tmp), lanes=lanes).read_text()
        self.entries = [f"{f.name()}_{kind}" for f in functions.values() for kind in ("batch", "lanes")
                        if f"int {f.name()}_{kind}(" in source]
        source += "".join(_TIMER_C.format(entry=e) for e in self.entries)
        flags = " ".join(target_flags(target))
        key = hashlib.sha256((source + c_compiler() + flags + ca.__version__).encode()).hexdigest()[:16]
        lib = folder / f"{label}-{target}-{key}.so"
        if not lib.is_file():
            src = folder / f"{label}-{target}-{key}.c"
            src.write_text(source)
            part = folder / f".{label}-{key}.{os.getpid()}.so"
            compile_shared([src], part, target=target)
            os.replace(part, lib)
        self.library = ctypes.CDLL(str(lib))
        self.functions = functions

    def bind(self, name: str, inputs, kind: str = "batch"):
        """A zero-argument call timing one C loop of ``name``'s ``kind`` entry over the samples of ``inputs``."""
        f = self.functions[name]
        n = inputs[0].shape[0]
        arrays = [np.ascontiguousarray(x, dtype=np.float64) for x in inputs]
        outs = [np.empty((n, f.nnz_out(j))) for j in range(f.n_out())]
        args = (ctypes.c_void_p * len(arrays))(*[a.ctypes.data for a in arrays])
        strides = (ctypes.c_long * len(arrays))(*[0 if a.ndim == 1 else a.shape[1] for a in arrays])
        res = (ctypes.c_void_p * len(outs))(*[o.ctypes.data for o in outs])
        entry = getattr(self.library, f"bench_time_{f.name()}_{kind}")
        entry.restype = ctypes.c_double

        def run() -> float:
            return entry(ctypes.c_long(n), args, strides, res) / n

        run.buffers = (arrays, outs, args, strides, res)
        run()  # warm-up: first touch of the output pages, instruction cache
        return run


def c_loop(label: str, functions: dict[str, ca.Function], target: str, lanes: bool = False) -> _CLoop:
    """The :class:`_CLoop` of build ``label``, its library named after the label (so that other benchmarks
    timing the same build share it)."""
    tag = hashlib.sha256(label.encode()).hexdigest()[:6]
    return _CLoop(functions, f"bench_pgk6_{tag}", target, lanes=lanes)


def textbook_lagrange(params) -> dict[str, ca.Function]:
    """Inverse dynamics in the textbook Lagrange form ``M(q_p) q_p_ddot + C(q_p, q_p_dot) + G(q_p)``
    (mass matrix, ``ca.jacobian`` of the momentum, gradients), no CSE: for information."""
    pose, vel, acc = ca.SX.sym("pose", 6), ca.SX.sym("vel", 6), ca.SX.sym("acc", 6)
    mp, visc, coul = ca.SX.sym("payload_mass"), ca.SX.sym("viscous", 6), ca.SX.sym("coulomb", 6)
    T, V, q, q_dot = energies(pose, vel, mp, params)
    M = ca.hessian(T, vel)[0]
    C = ca.mtimes(ca.jacobian(ca.gradient(T, vel), pose), vel) - ca.gradient(T, pose)
    Q = ca.mtimes(M, acc) + C + ca.gradient(V, pose)
    Qm = ca.solve(ca.jacobian(q, pose).T, Q) + visc * q_dot + coul * ca.tanh(q_dot / params.smoothing_velocity)
    return {"inverse_dynamics": ca.Function("inverse_dynamics", [pose, vel, acc, mp, visc, coul], [Qm],
                                            ["pose", "vel", "acc", "payload_mass", "viscous", "coulomb"], ["Qm"],
                                            {"cse": False})}


def _states(robot, n, seed=0):
    rng = np.random.default_rng(seed)
    box = np.array([0.04, 0.04, 0.03, 0.12, 0.08, 0.08])
    pose = robot.params.home_pose + rng.uniform(-1, 1, (n, 6)) * box
    vel = rng.uniform(-0.3, 0.3, (n, 6))
    acc = rng.uniform(-3, 3, (n, 6))
    return pose, vel, acc


def _print_table(title, header, rows):
    print(f"\n{title}")
    print("| " + " | ".join(header) + " |")
    print("|" + "|".join(["---"] + ["---:"] * (len(header) - 1)) + "|")
    for r in rows:
        print("| " + " | ".join(str(x) for x in r) + " |")


def _us(t) -> str:
    return "" if t is None else f"{t * 1e6:.3f}"


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=200000, help="samples per Robot batch")
    ap.add_argument("--loop", type=int, default=20000, help="distinct samples per C loop")
    ap.add_argument("--repeat", type=int, default=7, help="rounds (C loops) and repeats (Python) per median")
    args = ap.parse_args(argv)

    robot = Robot.default()
    params = robot.params
    newton_euler = "Newton-Euler (generated model)"
    coulomb_ne = "Newton-Euler, parameter set with Coulomb friction"
    builds = {
        _BASELINE: lagrange_functions(params, cse=False),
        _TEXTBOOK: textbook_lagrange(params),
        "Lagrange (CSE), the previous model": lagrange_functions(params),
        newton_euler: dynamics_functions(params),
        coulomb_ne: dynamics_functions(params.with_changes(coulomb=[0.7] * 6)),
    }
    with_lanes = (newton_euler, coulomb_ne)   # the lane kernels of the other builds are not timed
    _print_table(
        f"Operation counts, robot {params.name!r} (n_instructions / n_nodes)",
        ["formulation", "inverse_dynamics", "forward_dynamics"],
        [[label] + [f"{fns[k].n_instructions()} / {fns[k].n_nodes()}" if k in fns else ""
                    for k in ("inverse_dynamics", "forward_dynamics")] for label, fns in builds.items()],
    )

    m = args.loop
    pose, vel, acc = _states(robot, m, seed=1)
    mp, zero6, coul = np.array([params.payload_mass]), np.zeros(6), np.full(6, 0.7)
    Qm = robot.inverse_dynamics(pose, vel, acc)
    cases = {"inverse": ("inverse_dynamics", (pose, vel, acc, mp, zero6, coul)),
             "forward": ("forward_dynamics", (pose, vel, Qm, mp, zero6, coul))}
    runs, loops = {}, {}
    for target in _TARGETS:
        for label, fns in builds.items():
            loops[target, label] = loop = c_loop(label, fns, target, lanes=label in with_lanes)
            for case, (name, inputs) in cases.items():
                for kind in ("batch", "lanes"):
                    if f"{name}_{kind}" in loop.entries:
                        runs[target, label, kind, case] = loop.bind(name, inputs, kind)
    samples: dict = {key: [] for key in runs}
    for _ in range(args.repeat):      # every build and target takes turns, so load changes hit them alike
        for key, run in runs.items():
            samples[key].append(run())
    c_times = {key: float(np.median(ts)) for key, ts in samples.items()}
    rows = []
    for target, target_label in _TARGETS.items():
        base = c_times[target, _BASELINE, "batch", "inverse"]
        for label in builds:
            for kind, what in (("batch", "per-sample driver"), ("lanes", "lane kernel, SIMD across samples")):
                if (target, label, kind, "inverse") in c_times:
                    t_id = c_times[target, label, kind, "inverse"]
                    rows.append([target_label, f"{label}: {what}", _us(t_id), f"{t_id / base:.2f}x",
                                 _us(c_times.get((target, label, kind, "forward")))])
    _print_table(
        f"C loop, µs per evaluation ({m} samples per loop, median of {args.repeat} rounds; ratio to the "
        "baseline's inverse dynamics (per-sample driver) with the same target; coulomb = 0.7 N, which only the "
        "Lagrange forms and the Coulomb parameter set model)",
        ["target", "formulation: C entry point", "inverse dynamics", "vs baseline", "forward dynamics"],
        rows,
    )

    # through Robot: the Robot's own compiled build (native target, lane kernel), batch and one sample; each row
    # takes turns with the baseline's C loops, so that its ratios compare times of the same moments
    n = args.n
    robots = {newton_euler: robot, "Lagrange (CSE), the previous model": Robot(params, dynamics=lagrange_functions)}
    pose, vel, acc = _states(robot, n, seed=0)
    base_runs = {t: loops[t, _BASELINE].bind("inverse_dynamics", cases["inverse"][1]) for t in _TARGETS}
    results, rows, ratios, per_eval = {}, [], {}, {}
    for label, r in robots.items():
        r.inverse_dynamics(pose[:2], vel[:2], acc[:2])  # compile / load outside the timing
        results[label] = r.inverse_dynamics(pose, vel, acc)
    Qm_n = results[newton_euler]
    f = robot.functions["inverse_dynamics"]
    ev = robot.evaluators["inverse_dynamics"]
    prm = (mp, params.viscous, params.coulomb)
    threads = min(4, os.cpu_count() or 1)
    pool = ThreadPoolExecutor(threads)
    edges = np.linspace(0, n, threads + 1).astype(int)

    def on_threads():
        list(pool.map(lambda ab: robot.inverse_dynamics(pose[ab[0]:ab[1]], vel[ab[0]:ab[1]], acc[ab[0]:ab[1]]),
                      zip(edges[:-1], edges[1:])))

    k1, k2 = 5000, 300
    batch_id = f"Robot.inverse_dynamics, batch (N = {n}), {newton_euler}"
    direct_batch = f"its evaluator (CompiledFunction) called directly, batch (N = {n})"
    single = f"Robot.inverse_dynamics, one sample per Python call, {newton_euler}"
    direct_single = "its evaluator's call1, one sample per Python call"
    entries = [(f"Robot.inverse_dynamics, batch (N = {n}), {label}", n,
                lambda r=r: r.inverse_dynamics(pose, vel, acc)) for label, r in robots.items()]
    entries += [(f"Robot.forward_dynamics, batch (N = {n}), {label}", n,
                 lambda r=r: r.forward_dynamics(pose, vel, Qm_n)) for label, r in robots.items()]
    entries += [
        (f"Robot.inverse_dynamics, the same batch in {threads} chunks on a pool of {threads} threads", n, on_threads),
        (direct_batch, n, lambda: ev(pose, vel, acc, *prm, n=n)),
        (single, k1, lambda: [robot.inverse_dynamics(pose[k], vel[k], acc[k]) for k in range(k1)]),
        (direct_single, k1, lambda: [ev.call1(pose[k], vel[k], acc[k], *prm) for k in range(k1)]),
        (f"CasADi interpreted Function, one call per sample, {newton_euler}", k2,
         lambda: [f(pose[k], vel[k], acc[k], mp, zero6, zero6) for k in range(k2)]),
        (f"numpy Newton-Euler, vectorised (N = {n})", n, lambda: numpy_inverse_dynamics(params, pose, vel, acc)),
    ]
    for name, count, fn in entries:
        t_row, t_ref = [], {t: [] for t in _TARGETS}
        for _ in range(args.repeat):
            t_row.append(_median_time(fn, 1) / count)
            for t, run in base_runs.items():
                t_ref[t].append(run())
        t = float(np.median(t_row))
        tb = {k: float(np.median(v)) for k, v in t_ref.items()}
        per_eval[name] = t
        ratios[name] = {k: t / v for k, v in tb.items()}
        rows.append([name, _us(t)] + [x for k in _TARGETS for x in (_us(tb[k]), f"{t / tb[k]:.2f}x")])
    pool.shutdown()
    _print_table(
        f"Python entry points, µs per evaluation (median of {args.repeat}, each in turns with the baseline's C loop "
        "for both targets)",
        ["implementation", "µs / evaluation"] + [x for k in _TARGETS for x in (f"baseline, {k}", f"vs {k} baseline")],
        rows,
    )
    print(f"\nRobot's per-sample overhead (Robot minus its evaluator): batch "
          f"{_us(per_eval[batch_id] - per_eval[direct_batch])} µs of {_us(per_eval[batch_id])} µs; one sample "
          f"{_us(per_eval[single] - per_eval[direct_single])} µs of {_us(per_eval[single])} µs")

    d_lag = np.abs(results[newton_euler] - results["Lagrange (CSE), the previous model"]).max()
    d_np = np.abs(results[newton_euler] - numpy_inverse_dynamics(params, pose, vel, acc)).max()
    print(f"max |Newton-Euler - Lagrange| over the batch: {d_lag:.2e} N; max |Newton-Euler - numpy|: {d_np:.2e} N")
    for target in _TARGETS:
        base = c_times[target, _BASELINE, "batch", "inverse"]
        ratio = ratios[batch_id][target]
        c_ratio = c_times[target, newton_euler, "lanes", "inverse"] / base
        print(f"target batch inverse dynamics <= 0.25x the naive Lagrange ({target} baseline): {ratio:.2f}x through "
              f"Robot, {c_ratio:.2f}x in the C loop ({target} lane kernel) "
              f"({'met' if max(ratio, c_ratio) <= 0.25 else 'missed'})")
    for target in _TARGETS:
        t_fd = c_times[target, newton_euler, "batch", "forward"]
        print(f"target one forward-dynamics evaluation <= 0.5 µs: {_us(t_fd)} µs in the C loop (per-sample driver, "
              f"{target} target) ({'met' if t_fd <= 0.5e-6 else 'missed'})")


if __name__ == "__main__":
    main()
