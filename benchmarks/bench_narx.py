"""Benchmark of the NARX code: the on-line update, the feedforward per sample, and the whole paper study against today's.

Run:  /work/.venv/bin/python benchmarks/bench_narx.py [--repeats 5] [--baseline REVISION] [--one-by-one]

1. Microseconds per on-line update (estimate + one back-propagation step) of one 6-PGK network
   (12 inputs, 7 tanh hidden, 6 outputs) over the 2001-sample training trajectory:
   ``cosim.identification.fann.online_run`` with B = 1, ``NARX.partial_fit``, the identifier's
   ``OnlineLearner`` (one C call per sample, its bookkeeping included), against a straightforward
   per-sample numpy implementation written here (one ``np.outer`` per layer), all in the same run.
2. Microseconds per sample of the NARX feedforward (the scenario-c network, 30 inputs, 7 tanh
   hidden, 6 outputs, fed its measured forces): one evaluate + step of ``NarxOnnxBlock``
   (onnxruntime, the baseline) and of ``NarxCBlock`` (its generated C) from Python, and one macro
   step of a table source feeding each in the compiled run loop.
3. The whole default study (HTF + RBF, Steps 2-5, 20 weight sets, 2001 samples) with
   :func:`cosim.identification.study.algorithm.run_study`, in this tree and in the *baseline tree*
   (``--baseline``, default the merge-base of ``HEAD`` and ``main``: today's code), each with its
   local cluster and in-process, the runs alternated; wall time, and CPU time where the work runs in
   the measuring process (the in-process runs and this tree's cluster of threads). Then whether the results are the same (success rates, choices,
   SNR) and how far SNR values move when the numpy engine's initial weights move by one ulp.
   ``--one-by-one`` adds the networks run one by one with the straightforward per-sample loop (a
   timed sample, scaled to the study's network count).

Prints tables of medians and ratios.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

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


def _table(title, header, rows):
    print(f"\n## {title}")
    print("| " + " | ".join(header) + " |\n|" + "---|" * len(header))
    for r in rows:
        print("| " + " | ".join(str(x) for x in r) + " |")


def bench_update(data, repeats):
    from cosim.identification import fann
    from cosim.identification.narx import NARX
    from cosim.identification.online import OnlineLearner
    from cosim.identification.study.algorithm import _scaling
    from symbolic.narx.regressors import RegressorSpec

    i = data.training_index
    U, Y = data.poses[i], data.forces[i]
    uo, us, yo, ys = _scaling(data)
    spec = RegressorSpec.create(6, 6, 1, 1, 1)
    X, T = spec.build((U - uo) / us, (Y - yo) / ys)
    n = len(X)
    w = fann.init_weights(12, 7, 6, 0)
    rows = []
    base = median_time(lambda: straightforward_online(w["W1"], w["b1"], w["W2"], w["b2"], X, T, 0.25, "tanh"),
                       repeats) / n * 1e6
    rows.append(("per-sample numpy baseline (one network)", base, 1.0))
    eng = median_time(lambda: fann.online_run({k: v[None] for k, v in w.items()}, X, T, 0.25, "tanh"),
                      repeats) / n * 1e6
    rows.append(("cosim.identification.fann.online_run, B = 1", eng, base / eng))
    pf = median_time(lambda: NARX(1, 1, hidden=7, learning_rate=0.25, random_state=0).partial_fit(U, Y),
                     repeats) / n * 1e6
    rows.append(("NARX.partial_fit (incl. setup, metrics)", pf, base / pf))

    def compiled_learner():
        # the co-simulation identifier's engine: one C call per sample, the learner's bookkeeping included
        Us, Ys = (U - uo) / us, (Y - yo) / ys
        est = NARX(1, 1, hidden=7, learning_rate=0.25, random_state=0, scaling="none").partial_fit(Us[:2], Ys[:2])
        learner = OnlineLearner(est, 6, 6, capacity=n + 2)
        samples = np.hstack([Us, Ys])
        learn = learner.learn
        t0 = time.perf_counter()
        for row in samples:
            learn(row)
        return time.perf_counter() - t0

    cl = statistics.median(compiled_learner() for _ in range(repeats)) / n * 1e6
    rows.append(("cosim.identification.online.OnlineLearner.learn: one C call per sample, from Python", cl, base / cl))
    B = 440
    wb = {k: np.repeat(v[None], B, axis=0) for k, v in w.items()}
    eb = median_time(lambda: fann.online_run(wb, X, T, np.linspace(0.01, 1, B), "tanh"), repeats) / n / B * 1e6
    rows.append((f"cosim.identification.fann.online_run, B = {B} (per network)", eb, base / eb))
    from cosim.identification.study import engine

    ec = median_time(lambda: engine.online_run(wb, X, T, np.linspace(0.01, 1, B), "tanh"), repeats) / n / B * 1e6
    rows.append((f"cosim.identification.study.engine.online_run (C), B = {B} (per network)", ec, base / ec))
    _table("On-line update of one 6-PGK network (12-7-6, tanh), 2000 samples",
           ["implementation", "median us per update", "speed-up vs baseline"],
           [(name, f"{v:.2f}", f"{r:.2f}x") for name, v, r in rows])


def bench_feedforward(data, repeats):
    from cosim.identification.blocks import NarxCBlock, NarxOnnxBlock
    from cosim.identification.narx import NARX
    from cosim.identification.onnx import export_onnx
    from cosim.runtime.blocks import TableSource
    from cosim.runtime.system import System

    i = data.training_index
    U, Y = data.poses[i], data.forces[i]
    n = len(U)
    model = NARX(input_lags=3, output_lags=2, hidden=7, method="lm", max_iter=5, random_state=1).fit(U, Y)
    tmp = Path(tempfile.mkdtemp(prefix="bench_narx_"))
    onnx = export_onnx(model, tmp / "m.onnx")
    makers = {"NarxOnnxBlock (onnxruntime, float32), baseline": lambda: NarxOnnxBlock(onnx, "narx", feedback="measured"),
              "NarxCBlock (generated C, float64)": lambda: NarxCBlock(model, "narx", feedback="measured")}
    t = np.arange(n) * 1e-3
    python, loop = {k: [] for k in makers}, {k: [] for k in makers}
    for _ in range(repeats):
        for label, make in makers.items():
            blk = make()
            blk.setup(0.0, 1e-3, n)
            ev, st, u = blk.evaluate, blk.step, blk.u
            t0 = time.perf_counter()
            for k in range(n):
                u[:6] = U[k]
                u[6:] = Y[k]
                ev(k * 1e-3)
                st(k * 1e-3, 1e-3)
            python[label].append((time.perf_counter() - t0) / n)
            blk.close()
            system = System([TableSource("src", t, {"u": U, "y": Y}), make()], [("src.u", "narx.u"),
                                                                               ("src.y", "narx.y_meas")])
            res = system.run(t_end=t[-1], h=1e-3)
            loop[label].append(res.info["wall_time_s"] / (n - 1))
    base = statistics.median(python[next(iter(makers))])
    rows = []
    for label in makers:
        p, lp = statistics.median(python[label]), statistics.median(loop[label])
        rows.append((label, f"{1e6 * p:.2f}", f"{p / base:.2f}", f"{1e6 * lp:.2f}"))
    _table(f"NARX feedforward per sample (30-7-6, tanh, measured feedback), median of {repeats} x {n} samples",
           ["block", "us per evaluate + step from Python", "vs baseline", "us per macro step, table source + block, "
                                                                          "compiled loop (set-up included)"], rows)


# The baseline tree's study: one run per request, so that its runs alternate with this tree's.
WORKER = """
import json, sys, time
def main():
    from cosim.identification.study.algorithm import StudyConfig, load_paper_data, run_study
    data = load_paper_data(sys.argv[2])  # this tree's arrays: both trees study the same data
    print("READY", data.fingerprint(), getattr(StudyConfig(), "scaling", "envelope"), flush=True)
    first = True
    for line in sys.stdin:
        scheduler = line.strip()
        c0 = time.process_time()
        r = run_study(data, StudyConfig(), scheduler=scheduler, store=None, progress=False)
        cpu = time.process_time() - c0
        if first:
            json.dump(r.summary(), open(sys.argv[1], "w"), default=float)
            first = False
        print("RESULT", r.timings["total"], cpu, flush=True)
if __name__ == "__main__":
    main()
"""


def _baseline_tree(revision, tmp: Path) -> tuple[Path, str]:
    repo = Path(__file__).resolve().parents[1]
    revision = revision or subprocess.run(["git", "-C", str(repo), "merge-base", "HEAD", "main"], capture_output=True,
                                          text=True, check=True).stdout.strip()
    tree = tmp / "baseline"
    tree.mkdir()
    archive = subprocess.run(["git", "-C", str(repo), "archive", revision], capture_output=True, check=True).stdout
    subprocess.run(["tar", "-x", "-C", str(tree)], input=archive, check=True)
    commit = subprocess.run(["git", "-C", str(repo), "rev-parse", "--short", revision], capture_output=True,
                            text=True, check=True).stdout.strip()
    return tree, commit


def _compare(old: dict, new: dict) -> list[str]:
    """The differences of two study summaries: every choice and success rate, and the largest SNR change."""
    lines, worst = [], {}

    def walk(a, b, path):
        if isinstance(a, dict):
            for k in a:
                if k not in ("timings_s", "config"):  # the configuration is the same by construction
                    walk(a[k], b.get(k) if isinstance(b, dict) else None, f"{path}/{k}")
        elif isinstance(a, list):
            for i, (x, y) in enumerate(zip(a, b)):
                walk(x, y, f"{path}[{i}]")
        elif isinstance(a, float) and isinstance(b, float):
            if "snr" in path:
                key = path.split("/")[3] if path.count("/") >= 3 else path
                worst[key] = max(worst.get(key, 0.0), abs(a - b) if np.isfinite(a - b) else 0.0)
            elif a != b:
                lines.append(f"differs: {path}: {a} vs {b}")
        elif a != b:
            lines.append(f"differs: {path}: {a!r} vs {b!r}")

    walk(old, new, "")
    lines.append("success rates, choices and chosen weight sets: " + ("the same" if not lines else "see above"))
    lines += [f"largest |change| of a median SNR in {k}: {v:.3g} dB" for k, v in sorted(worst.items())]
    return lines


def _ulp_sensitivity(data):
    """How far the numpy engine's SNR_med moves when the initial weights move by one ulp, per gamma (tanh, n_h 5)."""
    from cosim.identification import fann
    from cosim.identification.study.algorithm import _scaling, _spec

    uo, us, yo, ys = _scaling(data, "envelope")
    i = data.training_index
    X, T = _spec(1, 1, 6, 6).build((data.poses[i] - uo) / us, (data.forces[i] - yo) / ys)
    W = [fann.init_weights(12, 5, 6, [0, s]) for s in range(20)]
    W = {k: np.stack([w[k] for w in W]) for k in W[0]}
    up = {k: np.nextafter(v, np.inf) for k, v in W.items()}
    signal = (data.forces[i][1:] ** 2).sum(axis=0)
    out = []
    for g in (0.05, 0.15, 0.25, 0.5):
        a, b = (fann.online_run(w, X, T, g, "tanh") for w in (W, up))
        s = [10 * np.log10(signal / (r.sq_error * ys ** 2)).mean(axis=1) for r in (a, b)]
        out.append(f"gamma {g}: max |change of SNR_med| {np.nanmax(np.abs(s[0] - s[1])):.2e} dB")
    return out


def bench_study(data, repeats, revision, one_by_one, sample):
    from cosim.identification.study.algorithm import StudyConfig, run_study

    tmp = Path(tempfile.mkdtemp(prefix="bench_study_"))
    tree, commit = _baseline_tree(revision, tmp)
    env = dict(os.environ, PYTHONPATH=str(tree))
    shared = tmp / "study_data.npz"
    np.savez(shared, pose=data.poses, Qm=data.forces)
    worker = subprocess.Popen([sys.executable, "-c", WORKER, str(tmp / "baseline_summary.json"), str(shared)],
                              stdin=subprocess.PIPE,
                              stdout=subprocess.PIPE, text=True, env=env, cwd=str(tree))
    ready = worker.stdout.readline().split()
    if ready[:1] != ["READY"] or ready[1] != data.fingerprint():
        raise RuntimeError(f"the baseline tree's study data differ from this tree's: {ready}")
    # the same study in both trees: this tree runs with the baseline's default scaling (it changed since)
    same = StudyConfig(scaling=ready[2] if len(ready) > 2 else "envelope")

    def baseline(scheduler):
        worker.stdin.write(scheduler + "\n")
        worker.stdin.flush()
        line = worker.stdout.readline().split()
        return float(line[1]), float(line[2])

    runs = {("this tree", s): [] for s in ("local", "sync")}
    runs.update({("today", s): [] for s in ("local", "sync")})
    result = None
    try:
        for _ in range(repeats):  # alternated: this tree and the baseline tree, each scheduler
            for s in ("local", "sync"):
                c0 = time.process_time()
                result = run_study(data, same, scheduler=s, store=None, progress=False)
                runs["this tree", s].append((result.timings["total"], time.process_time() - c0))
                runs["today", s].append(baseline(s))
    finally:
        worker.stdin.close()
        worker.wait(timeout=120)
    base = statistics.median(w for w, _ in runs["today", "local"])
    rows = []
    for (tree_, s), v in runs.items():
        wall = statistics.median(w for w, _ in v)
        # this process's CPU time holds the in-process runs, and this tree's local cluster (threads of this process);
        # the baseline's local cluster works in worker processes
        cpu = statistics.median(c for _, c in v) if s == "sync" or tree_ == "this tree" else None
        rows.append((f"{tree_} ({commit if tree_ == 'today' else 'HEAD'}), scheduler={s!r}", f"{wall:.2f}",
                     f"{cpu:.2f}" if cpu is not None else "(in the workers)", f"{wall / base:.2f}",
                     ", ".join(f"{w:.2f}" for w, _ in v)))
    if one_by_one is not None:
        rows.append(one_by_one(result, sample, base))
    _table(f"The whole default study: HTF + RBF, Steps 2-5, 20 weight sets, {data.poses.shape[1]}-sample trajectories, "
           f"median of {repeats} runs on {os.cpu_count()} CPUs",
           ["run", "wall s", "CPU s", "vs today, local cluster", "runs (wall s)"], rows)
    old = json.loads((tmp / "baseline_summary.json").read_text())
    new = json.loads(json.dumps(result.summary(), default=float))
    print("\nsame results as today:")
    for line in _compare(old, new):
        print(f"  {line}")
    print("numpy engine, initial weights moved by one ulp (the rounding sensitivity of the on-line dynamics):")
    for line in _ulp_sensitivity(data):
        print(f"  {line}")


def one_by_one_baseline(data):
    """The study's networks one by one with the straightforward loops, timed on a sample and scaled."""
    from cosim.identification import fann
    from cosim.identification.study.algorithm import StudyConfig, _scaling
    from symbolic.narx.regressors import RegressorSpec

    def row(result, sample, base):
        cfg = StudyConfig()
        uo, us, yo, ys = _scaling(data)
        i = data.training_index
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
            for _ in range(2):  # Step 5 with both scalings: training, then fresh and continued on each test
                for j in range(len(data.names)):
                    nets += [(act, ch["gamma"], ch["n_h"], ch["n_Q"], ch["n_qp"], j)] * (
                        cfg.n_weight_sets * (1 if j == i else 2))
        rng = np.random.default_rng(0)
        picked = [nets[k] for k in rng.choice(len(nets), min(sample, len(nets)), replace=False)]
        t0 = time.perf_counter()
        for s, (act, g, nh, nq, nqp, j) in enumerate(picked):
            sp = RegressorSpec.create(6, 6, nqp, nq, 1)
            Us, Ys = (data.poses[j] - uo) / us, (data.forces[j] - yo) / ys
            Xj, Tj = sp.build(Us, Ys)
            wj = fann.init_weights(sp.n_features, nh, 6, [0, s % cfg.n_weight_sets])
            with np.errstate(all="ignore"):
                (W1, b1, W2, b2), _ = straightforward_online(wj["W1"], wj["b1"], wj["W2"], wj["b2"], Xj, Tj, g, act)
                straightforward_freerun(W1, b1, W2, b2, sp.build_input_part(Us), Ys[: sp.max_lag], 6, nq, act)
        t = (time.perf_counter() - t0) / len(picked) * len(nets)
        return (f"one by one, per-sample numpy loops ({len(picked)} of {len(nets)} networks timed, scaled)",
                f"{t:.2f}", "", f"{t / base:.2f}", "")

    return row


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--baseline", default=None, help="git revision of today's code (default: merge-base of HEAD, main)")
    ap.add_argument("--one-by-one", action="store_true", help="also time the networks one by one (a scaled sample)")
    ap.add_argument("--sample", type=int, default=60, help="networks timed for the one-by-one row")
    args = ap.parse_args(argv)

    from cosim.identification.study.algorithm import load_paper_data

    t0 = time.perf_counter()
    data = load_paper_data()
    print(f"(trajectory generation, not part of the study: {time.perf_counter() - t0:.2f} s)")
    bench_update(data, args.repeats)
    bench_feedforward(data, args.repeats)
    bench_study(data, args.repeats, args.baseline, one_by_one_baseline(data) if args.one_by_one else None, args.sample)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
