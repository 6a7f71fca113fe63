"""Benchmark of the NARX identifier: on-line update cost of one network, and the whole paper study.

Run:  /work/.venv/bin/python benchmarks/bench_narx.py [--repeats 5] [--scheduler local|sync] [--full-baseline]

1. Microseconds per on-line update (estimate + one back-propagation step) of one 6-PGK network
   (12 inputs, 7 tanh hidden, 6 outputs) over the 2001-sample training trajectory:
   ``cosim.identification.fann.online_run`` with B = 1, ``NARX.partial_fit``, against a straightforward per-sample
   numpy implementation written here (one ``np.outer`` per layer), all in the same run.
2. The whole default study (HTF + RBF, Steps 2-5, 20 weight sets, 2001 samples) with
   :func:`cosim.identification.study.algorithm.run_study`, against the same networks run one by one with the
   straightforward per-sample loop (on-line pass + free-run of the final network, as the study
   does, Step 5 with both scalings). The one-by-one baseline is measured on a sample of the
   study's networks and scaled to the study's network count (``--full-baseline`` runs all of
   them: minutes).

Prints a table of medians and ratios.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np


def straightforward_online(W1, b1, W2, b2, X, T, gamma, activation):
    """Textbook per-sample back-propagation for one network (the baseline)."""
    W1, b1, W2, b2 = W1.copy(), b1.copy(), W2.copy(), b2.copy()
    sq = np.zeros(T.shape[1])
    for k in range(X.shape[0]):
        x = X[k]
        a = W1 @ x + b1
        if activation == "tanh":
            h = np.tanh(a)
            dh = 1.0 - h * h
        else:
            h = np.exp(-a * a)
            dh = -2.0 * a * h
        y = W2 @ h + b2
        e = T[k] - y
        sq += e * e
        delta = (W2.T @ e) * dh
        W2 += gamma * np.outer(e, h)
        b2 += gamma * e
        W1 += gamma * np.outer(delta, x)
        b1 += gamma * delta
    return (W1, b1, W2, b2), sq


def straightforward_freerun(W1, b1, W2, b2, Xu, y0, n_y, n_q, activation):
    """Textbook free-run simulation of one network with lags n_Q of the outputs."""
    hist = [y0[i] for i in range(len(y0))]
    out = np.empty((Xu.shape[0], n_y))
    for i in range(Xu.shape[0]):
        x = np.concatenate([Xu[i]] + [hist[-j] for j in range(1, n_q + 1)])
        a = W1 @ x + b1
        h = np.tanh(a) if activation == "tanh" else np.exp(-a * a)
        y = W2 @ h + b2
        out[i] = y
        hist.append(y)
    return out


def median_time(fn, repeats):
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--scheduler", default="local")
    ap.add_argument("--full-baseline", action="store_true")
    ap.add_argument("--sample", type=int, default=60, help="networks timed for the one-by-one baseline")
    args = ap.parse_args(argv)

    from cosim.identification import fann
    from cosim.identification.narx import NARX
    from symbolic.narx.regressors import RegressorSpec
    from cosim.identification.study.algorithm import StudyConfig, _scaling, load_paper_data, run_study

    t0 = time.perf_counter()
    data = load_paper_data()
    t_data = time.perf_counter() - t0
    i = data.training_index
    U, Y = data.poses[i], data.forces[i]
    uo, us, yo, ys = _scaling(data)
    spec = RegressorSpec.create(6, 6, 1, 1, 1)
    X, T = spec.build((U - uo) / us, (Y - yo) / ys)
    n = len(X)
    w = fann.init_weights(12, 7, 6, 0)

    rows = []
    base = median_time(lambda: straightforward_online(w["W1"], w["b1"], w["W2"], w["b2"], X, T, 0.25, "tanh"),
                       args.repeats) / n * 1e6
    rows.append(("per-sample numpy baseline (one network)", base, 1.0))
    eng = median_time(lambda: fann.online_run({k: v[None] for k, v in w.items()}, X, T, 0.25, "tanh"),
                      args.repeats) / n * 1e6
    rows.append(("cosim.identification.fann.online_run, B = 1", eng, base / eng))
    pf = median_time(lambda: NARX(1, 1, hidden=7, learning_rate=0.25, random_state=0).partial_fit(U, Y),
                     args.repeats) / n * 1e6
    rows.append(("NARX.partial_fit (incl. setup, metrics)", pf, base / pf))
    from cosim.identification.online import OnlineLearner

    def compiled_learner():
        # the co-simulation identifier's engine: one generated-C update per sample on fixed buffers
        Us, Ys = (U - uo) / us, (Y - yo) / ys
        est = NARX(1, 1, hidden=7, learning_rate=0.25, random_state=0, scaling="none").partial_fit(Us[:2], Ys[:2])
        learner = OnlineLearner(est, 6, 6, capacity=n + 2)
        samples = np.hstack([Us, Ys])
        t0 = time.perf_counter()
        for row in samples:
            learner.learn(row)
        return time.perf_counter() - t0

    cl = statistics.median(compiled_learner() for _ in range(args.repeats)) / n * 1e6
    rows.append(("cosim.identification.online.OnlineLearner, generated C, one sample per call", cl, base / cl))
    B = 440
    wb = {k: np.repeat(v[None], B, axis=0) for k, v in w.items()}
    eb = median_time(lambda: fann.online_run(wb, X, T, np.linspace(0.01, 1, B), "tanh"), args.repeats) / n / B * 1e6
    rows.append((f"cosim.identification.fann.online_run, B = {B} (per network)", eb, base / eb))
    print("\n## On-line update of one 6-PGK network (12-7-6, tanh), 2000 samples")
    print("| implementation | median us per update | speed-up vs baseline |\n|---|---|---|")
    for name, us_, r in rows:
        print(f"| {name} | {us_:.2f} | {r:.2f}x |")

    # ---- the whole study
    cfg = StudyConfig()
    t_study = []
    result = None
    for _ in range(max(1, min(args.repeats, 3))):
        result = run_study(data, cfg, scheduler=args.scheduler, store=None, progress=False)
        t_study.append(result.timings["total"])
    t_study_med = statistics.median(t_study)
    # the same networks one by one: list every (activation, gamma, n_h, n_Q, n_qp, trajectory) network
    nets = []
    for act, r in result.results.items():
        for sw, key in ((r.gamma, "gamma"), (r.hidden, "n_h"), (r.lags, "lags")):
            for v in sw.values:
                c = dict(r.gamma.fixed, gamma=r.chosen["gamma"]) if key != "gamma" else dict(r.gamma.fixed)
                if key == "gamma":
                    c["gamma"] = v
                elif key == "n_h":
                    c.update(sw.fixed, n_h=v)
                else:
                    c.update(sw.fixed, n_Q=v[0], n_qp=v[1])
                nets += [(act, c["gamma"], c["n_h"], c["n_Q"], c["n_qp"], i)] * cfg.n_weight_sets
        ch = r.chosen
        # Step 5 runs twice (with both scalings): training, then fresh and continued on each test trajectory
        for _ in range(2):
            for j in range(len(data.names)):
                reps = cfg.n_weight_sets * (1 if j == i else 2)
                nets += [(act, ch["gamma"], ch["n_h"], ch["n_Q"], ch["n_qp"], j)] * reps
    rng = np.random.default_rng(0)
    sample = nets if args.full_baseline else [nets[k] for k in rng.choice(len(nets), args.sample, replace=False)]
    t0 = time.perf_counter()
    for s, (act, g, nh, nq, nqp, j) in enumerate(sample):
        sp = RegressorSpec.create(6, 6, nqp, nq, 1)
        Us, Ys = (data.poses[j] - uo) / us, (data.forces[j] - yo) / ys
        Xj, Tj = sp.build(Us, Ys)
        wj = fann.init_weights(sp.n_features, nh, 6, [0, s % cfg.n_weight_sets])
        with np.errstate(all="ignore"):
            (W1, b1, W2, b2), _ = straightforward_online(wj["W1"], wj["b1"], wj["W2"], wj["b2"], Xj, Tj, g, act)
            straightforward_freerun(W1, b1, W2, b2, sp.build_input_part(Us), Ys[: sp.max_lag], 6, nq, act)
    t_sample = time.perf_counter() - t0
    t_base = t_sample / len(sample) * len(nets)
    print(f"\n## The whole default study: HTF + RBF, Steps 2-5, {cfg.n_weight_sets} weight sets, "
          f"{data.poses.shape[1]}-sample trajectories, {len(nets)} networks")
    print("| run | median wall time [s] | speed-up vs one-by-one |\n|---|---|---|")
    how = "all networks" if args.full_baseline else f"{len(sample)} networks timed, scaled to {len(nets)}"
    print(f"| one by one, per-sample numpy loops ({how}) | {t_base:.2f} | 1.00x |")
    print(f"| cosim.identification.study.algorithm.run_study, scheduler={args.scheduler!r} (incl. cluster start "
          f"{result.timings['startup']:.2f} s) | {t_study_med:.2f} | {t_base / t_study_med:.1f}x |")
    print(f"\n(trajectory generation, not part of the study: {t_data:.2f} s; study runs: "
          f"{', '.join(f'{t:.2f}' for t in t_study)} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
