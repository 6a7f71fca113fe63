"""The report of a PAM identification: model files, the NARX FMUs, figures and ``report.md`` beside the paper's figures.

Every sentence of ``report.md`` that reads a result is computed from the run's numbers; the
paper's own figures are the constants :data:`PAPER_MSSE`, :data:`PAPER_MAX_ERROR` and
:data:`PAPER_WEIGHTS`.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

import numpy as np

from cosim.experiments.pam.experiment import SAMPLING_PERIOD, PAMExperiment, load_experiment
from cosim.experiments.pam.identification import HYPERPARAMETERS, PAMIdentification, evaluate
from cosim.identification import metrics
from cosim.identification.narx import NARX
from cosim.io import atomic_output_dir, atomic_write_bytes, new_figure, relocate, sample_period, save_figure
from cosim.io.plots import PALETTE
from symbolic.pam2 import INPUT_NAMES, INPUT_UNITS

__all__ = ["PAPER_MSSE", "PAPER_MAX_ERROR", "PAPER_WEIGHTS", "weights_table", "write_report", "rescore",
           "summary_lines"]

_log = logging.getLogger(__name__)

#: MSSE after 100 back-propagation iterations, seed 001 section 3 ("Mean Sum of Scaled Error").
PAPER_MSSE = 0.002659
#: Validation error bound of seed 001 section 3 ("error < 0.01 [V]" for Uh1/Uh2).
PAPER_MAX_ERROR = 0.01
#: Number of weights in Table 2 of seed 001.
PAPER_WEIGHTS = 57

_INPUT_LABELS = ("y1(k)", "y2(k)", "yF(k)", "y1(k-1)", "y2(k-1)", "yF(k-1)", "u1(k-1)", "u2(k-1)")
_METHOD_NAMES = {"bp": "back-propagation", "lm": "Levenberg-Marquardt"}
_WORST_SHARE = 0.05  # the report locates the largest 5 % of the validation errors


def weights_table(model: NARX) -> str:
    """The weights as a Markdown table laid out like Table 2 of seed 001: one row per hidden
    unit (input weights j = 1..8, input bias, weights to outputs k = 1, 2), and a last row with
    the output biases. The weights act on the [-1, 1]-scaled channels (as in MATLAB's mapminmax)."""
    w = model.weights_
    W1, b1, W2, b2 = w["W1"], w["b1"], w["W2"], w["b2"]
    n_h, n_x = W1.shape
    labels = _INPUT_LABELS if n_x == len(_INPUT_LABELS) else tuple(str(j + 1) for j in range(n_x))
    head = ["i \\ j"] + [f"{j + 1}: {lab}" for j, lab in enumerate(labels)] + ["0 (bias)"]
    head += [f"W_kj, k={k + 1}" for k in range(W2.shape[0])]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for i in range(n_h):
        cells = [str(i + 1)] + [f"{W1[i, j]:.5g}" for j in range(n_x)] + [f"{b1[i]:.5g}"]
        cells += [f"{W2[k, i]:.5g}" for k in range(W2.shape[0])]
        lines.append("| " + " | ".join(cells) + " |")
    lines.append("| 0 (bias) | " + " | ".join([""] * (n_x + 1)) + " | " +
                 " | ".join(f"{v:.5g}" for v in b2) + " |")
    total = W1.size + b1.size + W2.size + b2.size
    lines.append("")
    lines.append(f"Total number of weighting values = {total} (seed 001 Table 2: {PAPER_WEIGHTS}).")
    return "\n".join(lines)


def write_report(result: PAMIdentification, out_dir, experiment: PAMExperiment | None = None) -> list[Path]:
    """Write ``model.json``, ``model.onnx``, the FMUs ``NARX_pam2_fmi2.fmu`` / ``NARX_pam2_fmi3.fmu`` (the
    network as generated C, its delay line as FMU state), ``report.md``, ``report.json`` and
    ``pam_identification.png`` into ``out_dir``, all or nothing; the experiment's files there stay
    (:func:`cosim.io.atomic_output_dir` with ``merge=True``).

    Returns the paths written.
    """
    from cosim.identification.onnx import export_onnx
    from fmus.models.narx import build_narx_fmus

    period = sample_period(experiment.t, name="t") if experiment is not None else SAMPLING_PERIOD
    summary = result.summary()
    if experiment is not None:
        summary["experiment"] = experiment.meta
    with atomic_output_dir(out_dir, merge=True) as tmp:
        paths = [result.model.save(tmp / "model.json"), export_onnx(result.model, tmp / "model.onnx")]
        _log.info(f"PAM report: the NARX_pam2 FMUs (FMI 2.0, 3.0) at the sample period {period:g} s")
        paths += list(build_narx_fmus(result.model.to_dict(), "pam2", period, out_dir=tmp).values())
        paths.append(atomic_write_bytes(tmp / "report.json", json.dumps(summary, indent=1).encode()))
        paths.append(_plot(result, tmp / "pam_identification.png"))
        paths.append(atomic_write_bytes(tmp / "report.md", _markdown(result, experiment).encode()))
    return relocate(paths, tmp, out_dir)


def rescore(out_dir) -> tuple[PAMIdentification, PAMExperiment]:
    """Score ``out_dir/model.json`` again on the experiment in ``out_dir`` (what ``cosim pam report`` does);
    the restarts, seed and method comparison of the identification are read back from ``report.json``.

    Raises
    ------
    FileNotFoundError
        No ``model.json``, or no experiment, in ``out_dir``.
    """
    out = Path(out_dir)
    model_path = out / "model.json"
    if not model_path.is_file():
        raise FileNotFoundError(f"no model in {out}: expected {model_path} (run 'cosim pam identify --out {out}')")
    experiment = load_experiment(out)
    result = evaluate(NARX.load(model_path), experiment)
    old = out / "report.json"
    if old.is_file():
        stored = json.loads(old.read_text())
        result.restarts = int(stored.get("restarts", result.restarts))
        result.chosen_seed = stored.get("chosen_seed", result.chosen_seed)
        result.comparison = stored.get("comparison", {}) or {}
    return result, experiment


def summary_lines(result: PAMIdentification) -> list[str]:
    """The headline figures of an identification beside the paper's, one line each."""
    v = result.scores["validation"]
    me = result.max_error["validation"]
    return [f"inverse NARX11 ({result.model.n_weights_} weights, {result.method}, "
            f"{len(result.model.loss_curve_)} iterations, best of {result.restarts})",
            f"  training MSSE (scaled)     {result.model.loss_curve_[-1]:.6g}   (paper {PAPER_MSSE})",
            f"  validation max error [V]   one-step {me['one_step'][0]:.4g}, {me['one_step'][1]:.4g}; "
            f"free-run {me['free_run'][0]:.4g}, {me['free_run'][1]:.4g}   (paper < {PAPER_MAX_ERROR})",
            f"  validation SNR [dB]        one-step {v['one_step'].snr_db[0]:.2f}, {v['one_step'].snr_db[1]:.2f}; "
            f"free-run {v['free_run'].snr_db[0]:.2f}, {v['free_run'].snr_db[1]:.2f}"]


def _span(window) -> str:
    return f"{window[0]:g}-{window[1]:g} s"


def _method_text(method: str) -> str:
    if method == "bp":
        hp = HYPERPARAMETERS["bp"]
        rate = f"adaptive rate from {hp['learning_rate']:g}" if hp.get("adaptive") else f"lr {hp['learning_rate']:g}"
        init = ", Nguyen-Widrow init" if hp.get("init") == "nguyen-widrow" else ""
        return f"batch back-propagation ({rate}, momentum {hp['momentum']:g}{init})"
    return _METHOD_NAMES[method]


def _errors_at_switches(target: np.ndarray, prediction: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per channel: the share of the largest errors (:data:`_WORST_SHARE` of the samples) that lie
    within one sample of a switch of that channel's voltage, and the share of all samples that do."""
    worst_share, base_share = [], []
    n = len(target)
    for j in range(target.shape[1]):
        switches = np.flatnonzero(np.diff(target[:, j]) != 0) + 1  # the first sample at the new level
        if switches.size == 0:
            worst_share.append(np.nan)
            base_share.append(0.0)
            continue
        near = np.zeros(n, dtype=bool)
        for d in (-1, 0, 1):
            near[np.clip(switches + d, 0, n - 1)] = True
        err = np.abs(prediction[:, j] - target[:, j])
        worst = np.argsort(err)[-max(1, int(round(_WORST_SHARE * n))):]
        worst_share.append(float(np.mean(near[worst])))
        base_share.append(float(np.mean(near)))
    return np.array(worst_share), np.array(base_share)


def _pair(values, fmt: str) -> str:
    return ", ".join(f"{v:{fmt}}" for v in values)


def _differences(result: PAMIdentification, experiment: PAMExperiment | None) -> list[str]:
    """The bullets of "Where and why the figures differ from the paper", read from the run."""
    me_one = result.max_error["validation"]["one_step"]
    target = result.targets["validation"]
    w = result.model.weights_
    n_h, n_x = w["W1"].shape
    loss = result.model.loss_curve_
    lines = [
        "- **The plant is a simulation.** The paper's arm, its geometry, masses and valve "
        "characteristics are not published; `symbolic/pam2/model.py` is a documented stand-in built "
        "from the datasheets of the parts in Table 1 plus stated assumptions. The numbers above "
        "describe that model, not the lab rig.",
        "- **Time alignment.** The paper's input y(k) is taken as the sensor sample at t(k+1), the "
        "first one the voltage u(k) can affect (see `cosim/experiments/pam/experiment.py`). With the reading "
        "at t(k), an inverse model cannot see a PRBS switch before it happens.",
    ]
    met = me_one < PAPER_MAX_ERROR
    verdict = ("met on both voltages" if met.all() else
               f"met on {' and '.join(n for n, m in zip(INPUT_NAMES, met) if m)} only" if met.any() else "not met")
    lines.append(f"- **The paper's < {PAPER_MAX_ERROR} V validation error is {verdict}**: the largest one-step "
                 f"error is {_pair(me_one, '.3g')} V ({', '.join(INPUT_NAMES)}), against voltage steps of up to "
                 f"{_pair(np.ptp(target, axis=0), '.3g')} V in the validation data.")
    worst, base = _errors_at_switches(target, result.predictions["validation"]["one_step"])
    if np.all(np.isfinite(worst)):
        lines.append(f"- **Where the errors are.** Of the largest {_WORST_SHARE:.0%} one-step validation errors, "
                     f"{_pair(100 * worst, '.0f')} % ({', '.join(INPUT_NAMES)}) lie within one sample of a switch "
                     f"of that voltage, where {_pair(100 * base, '.0f')} % of all samples do.")
    if len(loss) >= 10:
        k = len(loss) // 10
        lines.append(f"- **Convergence.** Over the last {k} of its {len(loss)} iterations the training MSSE "
                     f"(scaled) went from {loss[-k - 1]:.4g} to {loss[-1]:.4g} "
                     f"({100 * (loss[-1] - loss[-k - 1]) / loss[-k - 1]:+.1f} %).")
    if result.comparison:
        (other, c), = result.comparison.items()
        train_ratio = c["training_msse_scaled"] / loss[-1]
        valid_ratio = c["validation_msse_scaled_one_step"] / result.msse_scaled["validation"]["one_step"]
        lines.append(f"- **{_METHOD_NAMES[other]}** (the row above) reaches {train_ratio:.3g} times the training "
                     f"MSSE and {valid_ratio:.3g} times the one-step validation MSSE (scaled) of "
                     f"{_METHOD_NAMES[result.method]} on the same data.")
    if experiment is not None:
        levels = [len(np.unique(experiment.u[:, j])) for j in range(experiment.u.shape[1])]
        unseen = (" The voltages between the levels are never seen in training; "
                  "`cosim pam experiment --signal aprbs` spreads them." if max(levels) <= 2 else "")
        lines.append(f"- **Excitation.** The experiment's voltages take {' and '.join(map(str, levels))} "
                     f"distinct levels ({', '.join(INPUT_NAMES)}).{unseen}")
    lines += [
        f"- **What is compared.** The paper gives neither its scaling, nor the error definition behind "
        f"'MSSE {PAPER_MSSE}' and '< {PAPER_MAX_ERROR} V', nor its sampling rate, so the comparable part "
        f"is the structure and protocol: here {n_x} inputs, {n_h} tanh, {w['W2'].shape[0]} linear outputs, "
        f"{result.model.n_weights_} weights, {len(loss)} iterations, training {_span(result.windows['train'])}, "
        f"validation {_span(result.windows['validation'])}; in the paper 8 inputs, 5 tanh, 2 linear outputs, "
        f"{PAPER_WEIGHTS} weights, 100 iterations, training 40-80 s, validation 0-40 s.",
        "- **Weights.** Table 2's values belong to the paper's rig and scaling; ours act on "
        "[-1, 1]-scaled channels of the simulated arm, so only their layout is comparable.",
        "",
    ]
    return lines


def _markdown(result: PAMIdentification, experiment: PAMExperiment | None) -> str:
    v1, vf = result.scores["validation"]["one_step"], result.scores["validation"]["free_run"]
    me = result.max_error
    ms = result.msse_scaled
    meta = experiment.meta if experiment is not None else {}
    noise = meta.get("noise")
    noise_txt = ("off" if noise is None else
                 f"angle {noise['angle_rad']:g} rad, force {noise['force_N']:g} N (std)") if meta else "unknown"
    train_loss = result.model.loss_curve_[-1]
    train, valid = _span(result.windows["train"]), _span(result.windows["validation"])
    n_h, n_x = result.model.weights_["W1"].shape
    lines = [
        "# Inverse MIMO NARX11 model of the 2-axis PAM arm (seed 001)",
        "",
        f"Plant: simulated arm `{meta.get('parameter_set', '?')}` (`symbolic/pam2/model.py`), PRBS seed "
        f"{meta.get('prbs', {}).get('seed', '?')}, sampling {meta.get('dt_s', '?')} s, sensor noise {noise_txt}.",
        f"Network: {result.model.n_weights_} weights, {n_x} inputs `{', '.join(_INPUT_LABELS)}`, {n_h} tanh hidden, "
        f"linear outputs u1, u2. Training: {_method_text(result.method)}, {len(result.model.loss_curve_)} "
        f"iterations on {train}, best of {result.restarts} initial weight sets by training MSSE (seed "
        f"{result.chosen_seed}); validation on {valid}.",
        "",
        "## Against the paper",
        "",
        "| quantity | seed 001 | this run |",
        "|---|---|---|",
        f"| training MSSE, eq. (6), scaled voltages, after the last iteration | {PAPER_MSSE} | {train_loss:.6g} |",
        f"| validation MSSE (scaled), one-step / free-run | - | {ms['validation']['one_step']:.4g} / "
        f"{ms['validation']['free_run']:.4g} |",
        f"| validation MSSE (V^2), one-step / free-run | - | {v1.msse:.4g} / {vf.msse:.4g} |",
        f"| validation max error u1, u2 (V), one-step | < {PAPER_MAX_ERROR} | "
        f"{me['validation']['one_step'][0]:.4g}, {me['validation']['one_step'][1]:.4g} |",
        f"| validation max error u1, u2 (V), free-run | - | "
        f"{me['validation']['free_run'][0]:.4g}, {me['validation']['free_run'][1]:.4g} |",
        f"| validation SNR u1, u2 (dB), one-step | - | {v1.snr_db[0]:.2f}, {v1.snr_db[1]:.2f} |",
        f"| validation SNR u1, u2 (dB), free-run | - | {vf.snr_db[0]:.2f}, {vf.snr_db[1]:.2f} |",
        "",
        "SNR is eq. (6) of the 6-PGK paper applied to the voltages. One-step feeds the measured "
        "u(k-1); free-run feeds back the model's own previous estimate (the way it runs as a feedforward).",
        "",
        "## All measures",
        "",
        f"Training ({train}):",
        "",
        metrics.side_by_side(result.scores["train"]["one_step"], result.scores["train"]["free_run"], INPUT_UNITS),
        "",
        f"Validation ({valid}):",
        "",
        metrics.side_by_side(v1, vf, INPUT_UNITS),
        "",
    ]
    if result.comparison:
        (other, c), = result.comparison.items()
        lines += [
            f"Same data, same settings, trained by {_METHOD_NAMES[other]} instead: training MSSE (scaled) "
            f"{c['training_msse_scaled']:.4g}, validation MSSE (scaled, one-step) "
            f"{c['validation_msse_scaled_one_step']:.4g}, max error one-step "
            f"{', '.join(f'{v:.3g}' for v in c['validation_max_error_V_one_step'])} V, free-run "
            f"{', '.join(f'{v:.3g}' for v in c['validation_max_error_V_free_run'])} V, SNR one-step "
            f"{', '.join(f'{v:.1f}' for v in c['validation_snr_db_one_step'])} dB, free-run "
            f"{', '.join(f'{v:.1f}' for v in c['validation_snr_db_free_run'])} dB.",
            "",
        ]
    lines += [
        "## Weights (layout of Table 2)",
        "",
        weights_table(result.model),
        "",
        "![estimation and validation](pam_identification.png)",
        "",
        "## Where and why the figures differ from the paper",
        "",
        *_differences(result, experiment),
    ]
    return "\n".join(lines)


def _plot(result: PAMIdentification, path: Path) -> Path:
    fig, axes = new_figure(2, 2, figsize=(11, 6), sharex="col")
    for col, split in enumerate(("train", "validation")):
        t = result.t[split]
        for row in range(2):
            ax = axes[row, col]
            ax.plot(t, result.targets[split][:, row], "-", color=PALETTE[0], lw=1.2, label="measured u")
            ax.plot(t, result.predictions[split]["one_step"][:, row], "--", color=PALETTE[5], lw=1, label="one-step")
            ax.plot(t, result.predictions[split]["free_run"][:, row], ":", color=PALETTE[6], lw=1, label="free-run")
            ax.set_ylabel(f"u{row + 1} [{INPUT_UNITS[row]}]")
            ax.grid(alpha=0.3)
        title = {"train": "Estimation", "validation": "Validation"}[split]
        axes[0, col].set_title(f"{title} ({_span(result.windows[split])})")
        axes[1, col].set_xlabel("t [s]")
    axes[0, 0].legend(loc="best", fontsize=8)
    fig.tight_layout()
    return save_figure(fig, path, dpi=110)
