"""Benchmark of simulation-error (free-run) training on a Silverbox-like stand-in of the held-back real benchmark.

Run:  python benchmarks/bench_simerr.py [--peer-python /work/wt/simerr-peer/bin/python] [--old-parallel-iters 3]

Data: :mod:`silverbox_like` (a forced Duffing oscillator, 81920 training samples of random-phase
multisines, a 20000-sample "arrow" test, output noise), generated here, written to a temporary CSV.
Every model is trained through :func:`cosim.identification.workflow.identify` with the flags of the
held-back check (``--input-lags 10 --output-lags 10 --hidden 10 --input-delay 0``, train on the
multisines, validate on the arrow) and scored by the free-run RMSE on the arrow, started from its
first measured samples. The exported ``model_float64.onnx`` is run in free run with onnxruntime from
its metadata alone and must agree.

Compared in the same run:

* ``--method lm`` (series-parallel, the default training), 100 iterations;
* the previous parallel training (``--training parallel --method lm``: numpy forward sensitivities,
  per-sample Python loops), ``--old-parallel-iters`` iterations only (its full 100 take minutes per
  iteration pass; the time per iteration is reported and the 100-iteration time extrapolated);
* ``--training parallel`` with its defaults (the neural state-space model: the balanced ARX core plus tanh
  residuals, L-BFGS on the whole free run through generated C), the NARX network with the linear ARX bypass
  and growing horizons (``--model narx``), and the variants given by ``--variants``;
* jax-sysid's residual RNN (``peer_jax_sysid.py``) when ``--peer-python`` names a Python that has it.

Prints a table of free-run RMSE, the ratio to the best peer (or to the default parallel model when
there is no peer) and the training time; first, the cost of one evaluation of the free-run loss and
its gradient over the training record (generated C, reverse mode) against the previous per-sample
passes (the forward-sensitivity Jacobian and the trial free run), median of ``--repeats``.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import silverbox_like  # noqa: E402

from cosim.identification.narx import NARX  # noqa: E402
from cosim.identification.workflow import identify  # noqa: E402

LAGS = dict(input_lags=10, output_lags=10, input_delay=0, hidden=10, random_state=0)


def onnx_free_run(path, u, y):
    """Free run of an exported model with onnxruntime and its metadata only (the recipe of cosim.identification.onnx)."""
    import onnx
    import onnxruntime as ort

    meta = {p.key: p.value if p.key in ("format", "activation", "dtype") else json.loads(p.value)
            for p in onnx.load(str(path)).metadata_props}  # the README's rule: those are plain strings
    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    k0, cols, n_u = meta["max_lag"], meta["sample_columns"], len(meta["input_names"])
    s = np.zeros((len(u), n_u + len(meta["output_names"])))
    s[:, :n_u] = u.reshape(len(u), -1)
    s[:k0, n_u:] = y.reshape(len(y), -1)[:k0]
    lag = np.array([c[0] for c in cols])
    j = np.array([c[1] for c in cols])
    x = np.empty((1, len(cols)))
    for k in range(k0, len(u)):
        x[0] = s[k - lag, j]
        s[k, n_u:] = session.run(["y_hat"], {"regressor": x})[0][0]
    return s[k0:, n_u:]


def micro(data, repeats: int) -> None:
    """Microseconds per sample: value + gradient in generated C against the previous numpy passes."""
    import statistics

    from cosim.identification import fann
    from cosim.identification.narx import _freerun_sensitivity
    from cosim.identification.simerr import SimulationError

    a, b = data["train"]
    U, Y = data["u"][a:b, None], data["y"][a:b, None]
    net = NARX(**LAGS, training="parallel", method="lbfgs", max_iter=1, horizon=None)
    net._setup(U, Y, None, None, None, None)
    Us, Ys = net._scaled(U, Y)
    net._init_linear(Us, Ys)
    theta = net._pack(net.weights_)
    t0 = time.perf_counter()
    problem = SimulationError(net.spec_, LAGS["hidden"], "tanh", True, None).setup(Us, Ys)
    build = time.perf_counter() - t0
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        problem.loss_grad(theta)
        times.append(time.perf_counter() - t0)
    n = problem.n_samples
    from cosim.identification.statespace import _FreeRun

    nx, n_h = 10, LAGS["hidden"]
    ss_times = {}
    for segments in (1, 2):  # one free run; two on two threads (the default from 4000 samples on)
        ss = _FreeRun(nx, 1, 1, n_h, Us, Ys, net.spec_.max_lag, 0.0, segments)
        n_theta = ss._calls[0].in_sizes[0] + (segments - 1) * nx     # [weights, x0 per segment]
        theta_ss = 0.01 * np.random.default_rng(0).standard_normal(n_theta)
        ss_times[segments] = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            ss.loss_grad(theta_ss)
            ss_times[segments].append(time.perf_counter() - t0)
        ss.close()
    part = 2000
    k0 = net.spec_.max_lag
    Xu = net.spec_.build_input_part(Us[: part + k0])
    old, trial = [], []
    for _ in range(repeats):
        t0 = time.perf_counter()
        _freerun_sensitivity(net.weights_, Xu, Ys[:k0], net.spec_.output_columns, "tanh")
        old.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        fann.freerun_batch({k: v[None] for k, v in net.weights_.items()}, Xu, Ys[:k0], net.spec_.output_columns,
                           "tanh")
        trial.append(time.perf_counter() - t0)
    print(f"\none evaluation over the {n} training samples (lags 10/10, 10 tanh, linear bypass; {net.n_weights_} "
          f"parameters), median of {repeats}; generated C built and loaded in {build:.1f} s\n")
    print("| pass | s per record | us per sample |")
    print("|---|---:|---:|")
    med = statistics.median(times)
    print(f"| NARX free-run loss + gradient, generated C (reverse mode) | {med:.3f} | {1e6 * med / n:.2f} |")
    for segments, label in ((1, "one free run"), (2, "two segments on two threads (default)")):
        med = statistics.median(ss_times[segments])
        print(f"| state-space (nx 10, 10 + 10 tanh) free-run loss + gradient, generated C, {label} | {med:.3f} | "
              f"{1e6 * med / n:.2f} |")
    for name, ts in (("previous: forward-sensitivity Jacobian (numpy, per sample)", old),
                     ("previous: trial free run (numpy, per sample)", trial)):
        per = statistics.median(ts) / part
        print(f"| {name} | {per * n:.2f} (from {part} samples) | {1e6 * per:.2f} |")


def run_ours(label, estimator, csv, data, out_root):
    a, b = data["train"]
    c, d = data["test"]
    t0, c0 = time.perf_counter(), time.process_time()
    res = identify(csv, ["u"], ["y"], out_root / label.replace(" ", "_"), estimator=estimator,
                   train_range=f"{a}:{b}", validate_range=f"{c}:{d}")
    seconds, cpu = time.perf_counter() - t0, time.process_time() - c0
    model = res.model
    y_test = data["y"][c:d]
    pred = model.predict(data["u"][c:d, None], y_test[:, None], "free-run")[:, 0]
    k0 = model.max_lag_
    rmse = float(np.sqrt(np.mean((pred - y_test[k0:]) ** 2)))
    onnx_path = out_root / label.replace(" ", "_") / "model_float64.onnx"
    if hasattr(model, "weights_"):
        onnx_pred = onnx_free_run(onnx_path, data["u"][c:d], y_test)[:, 0]
    else:
        from cosim.identification.statespace import onnx_free_run_ss

        onnx_pred = onnx_free_run_ss(onnx_path, data["u"][c:d, None], y_test[:, None])[:, 0]
    onnx_rmse = float(np.sqrt(np.mean((onnx_pred - y_test[k0:]) ** 2)))
    extra = ""
    if getattr(model, "horizons_", None):
        extra = "horizons " + "/".join(str(h["horizon"]) for h in model.horizons_)
    return {"method": label, "test_rmse": rmse, "onnx_rmse": onnx_rmse, "seconds": seconds, "cpu": cpu,
            "iterations": len(model.loss_curve_), "note": extra}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--peer-python", default=None, help="a Python with jax-sysid (not a project dependency)")
    ap.add_argument("--peer-lbfgs", type=int, default=2000, help="L-BFGS iterations of the peer")
    ap.add_argument("--peer-json", default=None,
                    help="the JSON line peer_jax_sysid.py printed on the same data (instead of running it here)")
    ap.add_argument("--old-parallel-iters", type=int, default=2,
                    help="iterations of the previous parallel LM (0: skip it)")
    ap.add_argument("--variants", default="",
                    help="extra NARX --training parallel variants: full (one free run, no curriculum), no-linear, "
                         "adam")
    ap.add_argument("--seed", type=int, default=0, help="seed of the data set")
    ap.add_argument("--repeats", type=int, default=5, help="repeats of the per-evaluation timing")
    ap.add_argument("--only-timing", action="store_true", help="only the per-evaluation timing, no training")
    args = ap.parse_args()

    data = silverbox_like.make(args.seed)
    micro(data, args.repeats)
    if args.only_timing:
        return
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        csv = tmp / "silverbox_like.csv"
        from cosim.io import write_csv

        write_csv(csv, {"t": data["t"], "u": data["u"], "y": data["y"]}, units={"t": "s", "u": "V", "y": "V"})
        npz = tmp / "silverbox_like.npz"
        np.savez(npz, u=data["u"], y=data["y"], train=np.array(data["train"]), test=np.array(data["test"]))
        peer = None
        if args.peer_python and not args.peer_json:
            proc = subprocess.run([args.peer_python, str(Path(__file__).with_name("peer_jax_sysid.py")), str(npz),
                                   "--nx", "10", "--lbfgs", str(args.peer_lbfgs)],
                                  capture_output=True, text=True)
            if proc.returncode == 0:
                peer = json.loads(proc.stdout.strip().splitlines()[-1])
                peer["iterations"], peer["onnx_rmse"], peer["note"] = args.peer_lbfgs, float("nan"), "x0 by learn_x0"
            else:
                print(f"peer failed: {proc.stderr[-2000:]}", file=sys.stderr)
        out_root = tmp / "out"
        from cosim.identification.statespace import NeuralStateSpace

        rows.append(run_ours("parallel (default: --model ss, lbfgs)", NeuralStateSpace(**LAGS, method="lbfgs"), csv,
                             data, out_root))
        rows.append(run_ours("parallel --model narx (lbfgs, linear bypass, horizon auto)",
                             NARX(**LAGS, training="parallel", method="lbfgs", horizon="auto"), csv, data, out_root))
        variants = {"full": dict(horizon=None), "no-linear": dict(horizon="auto", linear=False),
                    "adam": dict(method="adam", horizon="auto")}
        for v in [s for s in args.variants.split(",") if s]:
            kw = dict(training="parallel", method="lbfgs", **variants[v])
            rows.append(run_ours(f"parallel {v}", NARX(**LAGS, **kw), csv, data, out_root))
        rows.append(run_ours("lm series-parallel", NARX(**LAGS, method="lm"), csv, data, out_root))
        if args.old_parallel_iters:
            r = run_ours(f"previous parallel lm, {args.old_parallel_iters} iterations",
                         NARX(**LAGS, method="lm", training="parallel", max_iter=args.old_parallel_iters),
                         csv, data, out_root)
            r["note"] = f"100 iterations ~ {100 * r['seconds'] / max(args.old_parallel_iters, 1):.0f} s"
            rows.append(r)
        if args.peer_json and Path(args.peer_json).is_file() and Path(args.peer_json).read_text().strip():
            # a result of peer_jax_sysid.py on the same data, run separately (read at the end, so it may finish
            # while this script trains)
            peer = json.loads(Path(args.peer_json).read_text().strip().splitlines()[-1])
            peer["note"] = "x0 by learn_x0; run separately on the same data"
        if peer is not None:
            peer.setdefault("note", "x0 by learn_x0")
            peer.update(iterations=args.peer_lbfgs, onnx_rmse=float("nan"), cpu=float("nan"))
            rows.append(peer)
    base = peer["test_rmse"] if peer is not None else rows[0]["test_rmse"]
    base_name = "the peer" if peer is not None else "the default parallel model"
    print(f"\nfree-run RMSE on the arrow (test), ratio to {base_name}; noise std 2e-4 V\n")
    print(f"| method | free-run RMSE [V] | ONNX free run [V] | vs {base_name} | wall time [s] | CPU time [s] | "
          "iterations | note |")
    print("|---|---:|---:|---:|---:|---:|---:|---|")
    for r in rows:
        print(f"| {r['method']} | {r['test_rmse']:.3e} | {r['onnx_rmse']:.3e} | {r['test_rmse'] / base:.2f}x | "
              f"{r['seconds']:.0f} | {r['cpu']:.0f} | {r['iterations']} | {r['note']} |")
    print("\nCPU time is that of this process, all its threads (the state-space model evaluates its two segments on "
          "two threads; numpy's BLAS may add more); the wall time includes waiting for other processes on a shared "
          "machine.")


if __name__ == "__main__":
    main()
