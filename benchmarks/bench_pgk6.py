"""Benchmark: 6-PGK inverse and forward dynamics, Newton-Euler against Lagrange, measured in one run.

    python benchmarks/bench_pgk6.py [--n 200000] [--loop 20000] [--repeat 7]

The baseline of every ratio is a *naive* CasADi SX Lagrange model of the same robot: the Lagrange
derivation of :func:`symbolic.pgk6.lagrange.lagrange_functions` built with ``cse=False``, generated
as C and timed in a C loop in the same run. Tables:

1. operation counts (``n_instructions`` / ``n_nodes``) of each formulation;
2. µs per evaluation in a C loop: each Function's generated C and batch driver
   (:func:`fmus.codegen.generate_c`) plus a small C timing loop, compiled into one library by
   :func:`fmus.codegen.compile_shared` with the project's flags, and, for information, with
   ``-O3 -march=native`` and ``-O3 -march=native -fno-semantic-interposition`` appended. Each
   timing is one C loop over ``--loop`` distinct samples; all builds and flag sets take turns,
   ``--repeat`` rounds, and the table gives the median. Build products go to the cache
   (``$PGK_COSIM_CACHE``/bench). For information, a textbook Lagrange form (``M q_ddot + C + G``
   with ``ca.jacobian``, no CSE) is timed beside the baseline;
3. µs per evaluation through :class:`symbolic.pgk6.Robot` on ``(N, 6)`` arrays (the Robot's own
   compiled build, project flags), the single-sample Python call, CasADi's interpreter and a
   vectorised numpy Newton-Euler, each against the baseline's C loop with the project flags;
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
from pathlib import Path

import casadi as ca
import numpy as np

from fmus.codegen import cache_dir, c_compiler, compile_shared, generate_c
from symbolic.pgk6 import Robot
from symbolic.pgk6.dynamics import dynamics_functions
from symbolic.pgk6.lagrange import energies, lagrange_functions

_FLAG_SETS = {"project flags": (), "-O3 -march=native": ("-O3", "-march=native"),
              "-O3 -march=native -fno-semantic-interposition": ("-O3", "-march=native", "-fno-semantic-interposition")}
_BASELINE = "naive Lagrange (no CSE): baseline"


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
double bench_time_{name}(long n, const casadi_real** args, const long* strides, casadi_real** res) {{
  struct timespec t0, t1;
  clock_gettime(CLOCK_MONOTONIC, &t0);
  {name}_batch(n, args, strides, res);
  clock_gettime(CLOCK_MONOTONIC, &t1);
  return (double)(t1.tv_sec - t0.tv_sec) + 1e-9 * (double)(t1.tv_nsec - t0.tv_nsec);
}}
"""


class _CLoop:
    """Functions compiled into one library with a C timing loop each (seconds per evaluation)."""

    def __init__(self, functions: dict[str, ca.Function], label: str, extra_flags=()):
        folder = cache_dir() / "bench"
        folder.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory() as tmp:
            source = generate_c(list(functions.values()), label, Path(tmp)).read_text()
        source += "".join(_TIMER_C.format(name=f.name()) for f in functions.values())
        key = hashlib.sha256((source + c_compiler() + " ".join(extra_flags) + ca.__version__).encode()).hexdigest()[:16]
        lib = folder / f"{label}-{key}.so"
        if not lib.is_file():
            src = folder / f"{label}-{key}.c"
            src.write_text(source)
            part = folder / f".{label}-{key}.{os.getpid()}.so"
            compile_shared([src], part, extra_flags=extra_flags)
            os.replace(part, lib)
        self.library = ctypes.CDLL(str(lib))
        self.functions = functions
        self._bound: dict = {}

    def bind(self, name: str, inputs):
        """A zero-argument call timing one C loop of ``name`` over the samples of ``inputs``."""
        f = self.functions[name]
        n = inputs[0].shape[0]
        arrays = [np.ascontiguousarray(x, dtype=np.float64) for x in inputs]
        outs = [np.empty((n, f.nnz_out(j))) for j in range(f.n_out())]
        args = (ctypes.c_void_p * len(arrays))(*[a.ctypes.data for a in arrays])
        strides = (ctypes.c_long * len(arrays))(*[0 if a.ndim == 1 else a.shape[1] for a in arrays])
        res = (ctypes.c_void_p * len(outs))(*[o.ctypes.data for o in outs])
        entry = getattr(self.library, f"bench_time_{f.name()}")
        entry.restype = ctypes.c_double

        def run() -> float:
            return entry(ctypes.c_long(n), args, strides, res) / n

        run.buffers = (arrays, outs, args, strides, res)
        run()  # warm-up: first touch of the output pages, instruction cache
        return run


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
    builds = {
        _BASELINE: lagrange_functions(params, cse=False),
        "textbook Lagrange (no CSE), information": textbook_lagrange(params),
        "Lagrange (CSE), the previous model": lagrange_functions(params),
        "Newton-Euler (generated model)": dynamics_functions(params),
        "Newton-Euler, parameter set with Coulomb friction": dynamics_functions(params.with_changes(coulomb=[0.7] * 6)),
    }
    newton_euler = "Newton-Euler (generated model)"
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
    runs = {}
    for flags_label, flags in _FLAG_SETS.items():
        for label, fns in builds.items():
            tag = hashlib.sha256(label.encode()).hexdigest()[:6]
            loop = _CLoop(fns, f"bench_pgk6_{tag}", flags)
            for case, (name, inputs) in cases.items():
                if name in fns:
                    runs[flags_label, label, case] = loop.bind(name, inputs)
    samples: dict = {key: [] for key in runs}
    for _ in range(args.repeat):      # every build and flag set takes turns, so load changes hit them alike
        for key, run in runs.items():
            samples[key].append(run())
    c_times = {key: float(np.median(ts)) for key, ts in samples.items()}
    rows = []
    for flags_label in _FLAG_SETS:
        base = c_times[flags_label, _BASELINE, "inverse"]
        for label in builds:
            t_id = c_times[flags_label, label, "inverse"]
            rows.append([flags_label, label, _us(t_id), f"{t_id / base:.2f}x",
                         _us(c_times.get((flags_label, label, "forward")))])
    _print_table(
        f"C loop, µs per evaluation ({m} samples per loop, median of {args.repeat} rounds; ratio to the "
        "baseline's inverse dynamics with the same flags; coulomb = 0.7 N, which only the Lagrange forms and "
        "the Coulomb parameter set model)",
        ["flags", "formulation", "inverse dynamics", "vs baseline", "forward dynamics"],
        rows,
    )

    # through Robot: the Robot's own compiled build (project flags), batch and one sample; each row
    # takes turns with the baseline's C loop, so that its ratio compares times of the same moments
    n = args.n
    robots = {newton_euler: robot, "Lagrange (CSE), the previous model": Robot(params, dynamics=lagrange_functions)}
    pose, vel, acc = _states(robot, n, seed=0)
    baseline_loop = _CLoop(builds[_BASELINE], "bench_pgk6_" + hashlib.sha256(_BASELINE.encode()).hexdigest()[:6])
    base_run = baseline_loop.bind("inverse_dynamics", cases["inverse"][1])
    results, rows, ratios = {}, [], {}
    for label, r in robots.items():
        r.inverse_dynamics(pose[:2], vel[:2], acc[:2])  # compile / load outside the timing
        results[label] = r.inverse_dynamics(pose, vel, acc)
    Qm_n = results[newton_euler]
    f = robot.functions["inverse_dynamics"]
    k1, k2 = 2000, 300
    entries = [(f"Robot.inverse_dynamics, batch (N = {n}), {label}", n, lambda r=r: r.inverse_dynamics(pose, vel, acc))
               for label, r in robots.items()]
    entries += [(f"Robot.forward_dynamics, batch (N = {n}), {label}", n, lambda r=r: r.forward_dynamics(pose, vel, Qm_n))
                for label, r in robots.items()]
    entries += [
        (f"Robot.inverse_dynamics, one sample per Python call, {newton_euler}", k1,
         lambda: [robot.inverse_dynamics(pose[k], vel[k], acc[k]) for k in range(k1)]),
        (f"CasADi interpreted Function, one call per sample, {newton_euler}", k2,
         lambda: [f(pose[k], vel[k], acc[k], mp, zero6, zero6) for k in range(k2)]),
        (f"numpy Newton-Euler, vectorised (N = {n})", n, lambda: numpy_inverse_dynamics(params, pose, vel, acc)),
    ]
    for name, count, fn in entries:
        t_row, t_ref = [], []
        for _ in range(args.repeat):
            t_row.append(_median_time(fn, 1) / count)
            t_ref.append(base_run())
        t, tb = float(np.median(t_row)), float(np.median(t_ref))
        ratios[name] = t / tb
        rows.append([name, _us(t), _us(tb), f"{t / tb:.2f}x"])
    _print_table(
        f"Python entry points, µs per evaluation (median of {args.repeat}, each in turns with the baseline's C loop "
        "with the project flags)",
        ["implementation", "µs / evaluation", "baseline, same turns", "vs baseline"],
        rows,
    )

    d_lag = np.abs(results[newton_euler] - results["Lagrange (CSE), the previous model"]).max()
    d_np = np.abs(results[newton_euler] - numpy_inverse_dynamics(params, pose, vel, acc)).max()
    print(f"\nmax |Newton-Euler - Lagrange| over the batch: {d_lag:.2e} N; max |Newton-Euler - numpy|: {d_np:.2e} N")
    ratio = ratios[entries[0][0]]
    t_base = c_times["project flags", _BASELINE, "inverse"]
    t_fd = c_times["project flags", newton_euler, "forward"]
    print(f"target batch inverse dynamics <= 0.25x the naive Lagrange: {ratio:.2f}x through Robot, "
          f"{c_times['project flags', newton_euler, 'inverse'] / t_base:.2f}x in the C loop "
          f"({'met' if ratio <= 0.25 else 'missed'})")
    print(f"target one forward-dynamics evaluation <= 0.5 µs: {_us(t_fd)} µs in the C loop with the project flags "
          f"({'met' if t_fd <= 0.5e-6 else 'missed'})")


if __name__ == "__main__":
    main()
