"""Benchmark: 6-PGK inverse dynamics per evaluation, four ways, measured in one run.

    python benchmarks/bench_pgk6.py [--n 20000] [--repeat 7]

Rows: the generated C in batch (``Robot.inverse_dynamics`` on (N, 6) arrays), the single-sample
Python call, CasADi's interpreted Function (one call per sample, and ``Function.map`` over N),
and a plain vectorised numpy Newton-Euler implementation (the baseline of the ratios). Prints
medians over ``--repeat`` runs, the ratio to the numpy baseline, the agreement with it, and the
peak memory.
"""

from __future__ import annotations

import argparse
import resource
import time
import tracemalloc

import numpy as np

from symbolic.pgk6 import Robot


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
    n = pose.shape[0]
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
    del n
    return p.slider_masses * (q_ddot + p.gravity * p.rail_directions[:, 2]) + f * np.einsum(
        "nki,ki->nk", unit, p.rail_directions)


def _median_time(fn, repeat):
    ts = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts))


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=20000, help="samples per batch")
    ap.add_argument("--repeat", type=int, default=7)
    args = ap.parse_args(argv)

    robot = Robot.default()
    rng = np.random.default_rng(0)
    n = args.n
    box = np.array([0.04, 0.04, 0.03, 0.12, 0.08, 0.08])
    pose = robot.params.home_pose + rng.uniform(-1, 1, (n, 6)) * box
    vel = rng.uniform(-0.3, 0.3, (n, 6))
    acc = rng.uniform(-3, 3, (n, 6))
    robot.inverse_dynamics(pose[:2], vel[:2], acc[:2])  # compile / load outside the timing

    rows = []
    t_np = _median_time(lambda: numpy_inverse_dynamics(robot.params, pose, vel, acc), args.repeat) / n
    rows.append(("numpy Newton-Euler, vectorised (baseline)", t_np))
    rows.append(("generated C, batch", _median_time(lambda: robot.inverse_dynamics(pose, vel, acc), args.repeat) / n))
    m = 2000
    rows.append(("generated C, single-sample Python call", _median_time(
        lambda: [robot.inverse_dynamics(pose[k], vel[k], acc[k]) for k in range(m)], args.repeat) / m))
    f = robot.functions["inverse_dynamics"]
    mp, z = robot.params.payload_mass, np.zeros(6)
    m2 = 300
    rows.append(("CasADi interpreted Function, one call per sample", _median_time(
        lambda: [f(pose[k], vel[k], acc[k], mp, z, z) for k in range(m2)], args.repeat) / m2))
    fmap = f.map(n)
    zn = np.zeros((6, n))
    rows.append(("CasADi interpreted Function.map(N)", _median_time(
        lambda: fmap(pose.T, vel.T, acc.T, np.full((1, n), mp), zn, zn), max(3, args.repeat // 2)) / n))
    # peak memory in a separate pass: tracing allocations would slow the Python-side rows above
    tracemalloc.start()
    robot.inverse_dynamics(pose, vel, acc)
    _, peak_py = tracemalloc.get_traced_memory()
    tracemalloc.stop()

    diff = np.abs(robot.inverse_dynamics(pose, vel, acc) - numpy_inverse_dynamics(robot.params, pose, vel, acc)).max()
    print(f"6-PGK inverse dynamics, robot {robot.params.name!r}, N = {n}, median of {args.repeat} runs")
    print(f"| {'implementation':<50} | {'us / evaluation':>15} | {'vs numpy':>9} |")
    print(f"|{'-' * 52}|{'-' * 17}:|{'-' * 10}:|")
    for name, t in rows:
        print(f"| {name:<50} | {t * 1e6:>15.3f} | {t_np / t:>8.2f}x |")
    print(f"max |C - numpy| over the batch: {diff:.2e} N")
    print(f"peak memory of one batch call (N = {n}): Python allocations {peak_py / 2**20:.1f} MiB; "
          f"process max RSS {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MiB")
    print("targets: <= 1 us per evaluation in batch, <= 20 us per single-sample Python call")


if __name__ == "__main__":
    main()
