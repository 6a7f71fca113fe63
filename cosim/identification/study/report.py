"""The study report: success-rate figures like Figs. 4-7, tables like Tables 1-2 of the 6-PGK paper, Step 5 and
the ARX baseline, in Markdown with PNG figures, set beside the paper's published numbers.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from cosim.io import atomic_output_dir, save_figure
from cosim.identification.study.algorithm import StudyConfig, StudyResult

__all__ = ["write_report", "PAPER_TABLES", "PAPER_CHOICES"]

#: Table 1 (HTF, n_h = 7, gamma = 0.25) and Table 2 (RBF, n_h = 6, gamma = 0.25): success rates [%]
#: indexed [n_Q - 1][n_qp - 1], None where n_qp > n_Q.
PAPER_TABLES = {
    "tanh": [[100, None, None, None, None], [100, 75, None, None, None], [90, 70, 35, None, None],
             [60, 55, 15, 20, None], [45, 35, 20, 20, 10]],
    "rbf": [[100, None, None, None, None], [95, 85, None, None, None], [85, 85, 65, None, None],
            [75, 70, 45, 40, None], [60, 65, 40, 30, 15]],
}
#: The parameters the paper's algorithm chose (section 3.3).
PAPER_CHOICES = {"tanh": {"gamma": 0.25, "n_h": 7, "n_Q": 1, "n_qp": 1},
                 "rbf": {"gamma": 0.25, "n_h": 6, "n_Q": 1, "n_qp": 1}}
_LABEL = {"tanh": "HTF (tanh)", "rbf": "RBF"}
_FIG = {"tanh": ("Fig. 4", "Fig. 5"), "rbf": ("Fig. 6", "Fig. 7")}


def _fmt(v, nd=1):
    if v is None:
        return "n/a"
    v = float(v)
    if np.isnan(v):
        return "n/a"
    if np.isinf(v):
        return "inf" if v > 0 else "-inf"
    return f"{v:.{nd}f}"


def _median_med(a: np.ndarray) -> float:
    """Median over weight sets of SNR_med, diverged runs as -inf."""
    m = np.nan_to_num(a.mean(axis=-1), nan=-np.inf)
    return float(np.median(m))


def _curve(ax_sr, sweep, xlabel, title):
    x = np.arange(len(sweep.values))
    ax_sr.bar(x, sweep.success_rate, color="#4477aa", alpha=0.8, label="success rate [%]")
    ax_sr.set_ylim(0, 105)
    ax_sr.set_ylabel("success rate [%]")
    ax_sr.set_xticks(x)
    ax_sr.set_xticklabels([f"{v:g}" if isinstance(v, float) else str(v) for v in sweep.values], rotation=60,
                          fontsize=7)
    ax_sr.set_xlabel(xlabel)
    ax_sr.set_title(title, fontsize=8)
    ax2 = ax_sr.twinx()
    med = sweep.median_snr_med
    fr = np.array([_median_med(sweep.freerun_snr[i]) for i in range(len(x))])
    med_p = np.where(np.isfinite(med), med, np.nan)
    fr_p = np.where(np.isfinite(fr), fr, np.nan)
    ax2.plot(x, med_p, "o-", color="#cc6677", label="median SNR_med, on-line (one-step)")
    ax2.plot(x, fr_p, "s--", color="#999933", label="median SNR_med, free-run")
    ax2.axhline(sweep.threshold_db, color="k", lw=0.8, ls=":", label="SNR_thold")
    finite = np.concatenate([med_p[np.isfinite(med_p)], fr_p[np.isfinite(fr_p)], [sweep.threshold_db]])
    ax2.set_ylim(finite.min() - 3, finite.max() + 3)
    ax2.set_ylabel("SNR_med [dB] (diverged runs: gaps)")
    h1, l1 = ax_sr.get_legend_handles_labels()
    h2, l2 = ax2.get_legend_handles_labels()
    return h1 + h2, l1 + l2


def _figures(result: StudyResult, out: Path) -> dict:
    import matplotlib.pyplot as plt

    files = {}
    for act, r in result.results.items():
        fg, fh = _FIG.get(act, ("", ""))
        for sweep, xl, name, figname in ((r.gamma, "learning rate gamma", f"success_gamma_{act}.png", fg),
                                         (r.hidden, "hidden neurons n_h", f"success_nh_{act}.png", fh)):
            fig, ax = plt.subplots(figsize=(6.8, 4.2))
            fixed = ", ".join(f"{k} = {v:g}" for k, v in sweep.fixed.items())
            handles, labels = _curve(ax, sweep, xl,
                                     f"{figname}-like: success rates of {sweep.parameter}, {_LABEL[act]} ({fixed})")
            fig.legend(handles, labels, loc="lower center", ncol=2, fontsize=7, frameon=False)
            fig.tight_layout(rect=(0, 0.12, 1, 1))
            save_figure(fig, out / name, dpi=110)
            files[(act, sweep.parameter)] = name
    # Figs. 8-9-like: the chosen networks continuing on-line on the first test trajectory
    from cosim.identification.narx import NARX

    test = next(n for n in result.data_names if n != result.training_name)
    j = result.data_names.index(test)
    data = result.data
    if data is not None:
        for act, r in result.results.items():
            model = NARX.from_dict(r.chosen_model)
            U, Y = data.poses[j], data.forces[j]
            model.partial_fit(U, Y)
            k0 = model.max_lag_
            est = model.online_estimates_
            t = np.arange(len(Y))[k0:]
            fig, axes = plt.subplots(2, 1, figsize=(6.8, 5.0), sharex=True)
            for i in range(Y.shape[1]):
                axes[0].plot(t, Y[k0:, i], lw=1.0, color=f"C{i}")
                axes[0].plot(t, est[:, i], lw=0.8, ls="--", color=f"C{i}")
                axes[1].plot(t, Y[k0:, i] - est[:, i], lw=0.6, color=f"C{i}", label=f"Qm_{i + 1}")
            axes[0].set_ylabel("Qm [N] (solid) and estimate (dashed)")
            axes[1].set_ylabel("estimation error [N]")
            axes[1].set_xlabel("sample k")
            axes[1].legend(fontsize=6, ncol=6)
            axes[0].set_title(f"Figs. 8-9-like: chosen {_LABEL[act]} network (weight set #{r.chosen_set}) continuing "
                              f"on-line on {test}", fontsize=8)
            fig.tight_layout()
            name = f"estimates_{act}.png"
            save_figure(fig, out / name, dpi=110)
            files[(act, "estimates")] = name
    return files


def _table_md(act: str, r) -> list[str]:
    n = max(v[0] for v in r.lags.values)
    sr = dict(zip([tuple(v) for v in r.lags.values], r.lags.success_rate))
    med = dict(zip([tuple(v) for v in r.lags.values], r.lags.median_snr_med))
    paper = PAPER_TABLES.get(act)
    lines = ["| n_Q \\ n_qp | " + " | ".join(str(q) for q in range(1, n + 1)) + " |",
             "|---|" + "---|" * n]
    for nq in range(1, n + 1):
        cells = []
        for nqp in range(1, n + 1):
            if nqp > nq:
                cells.append("-")
                continue
            p = paper[nq - 1][nqp - 1] if paper and nq <= 5 and nqp <= 5 else None
            cells.append(f"**{sr[(nq, nqp)]:.0f}** ({p if p is not None else 'n/a'}) "
                         f"[{_fmt(med[(nq, nqp)])} dB]")
        lines.append(f"| {nq} | " + " | ".join(cells) + " |")
    return lines


def _sweep_md(sweep) -> list[str]:
    head = "| " + sweep.parameter + " | " + " | ".join(
        f"{v:g}" if isinstance(v, float) else str(v) for v in sweep.values) + " |"
    lines = [head, "|---|" + "---|" * len(sweep.values)]
    lines.append("| success rate [%] | " + " | ".join(f"{v:.0f}" for v in sweep.success_rate) + " |")
    lines.append("| median SNR_med on-line [dB] | " + " | ".join(_fmt(v) for v in sweep.median_snr_med) + " |")
    fr = [_median_med(sweep.freerun_snr[i]) for i in range(len(sweep.values))]
    lines.append("| median SNR_med free-run [dB] | " + " | ".join(_fmt(v) for v in fr) + " |")
    div = np.isnan(sweep.snr_med).mean(axis=1) * 100
    lines.append("| diverged runs [%] | " + " | ".join(f"{v:.0f}" for v in div) + " |")
    return lines


def _scaling_text(mode: str, n_traj: int) -> str:
    return f"operating envelope (all {n_traj} trajectories)" if mode == "envelope" else "training trajectory alone"


def _other(mode: str) -> str:
    return "training" if mode == "envelope" else "envelope"


def _step5_md(step5: dict, chosen_set, threshold) -> list[str]:
    head = ("| test trajectory | SR fresh [%] | on-line fresh | free-run fresh | SR continued [%] | on-line continued "
            "| free-run continued |")
    sep = "|---|---|---|---|---|---|---|"
    if chosen_set is not None:
        head += " chosen set: on-line continued | chosen set: free-run continued |"
        sep += "---|---|"
    lines = [head, sep]
    for name, d in step5.items():
        srf = 100 * np.mean(np.nan_to_num(d["online_fresh"].mean(axis=1), nan=-np.inf) > threshold)
        src = 100 * np.mean(np.nan_to_num(d["online_continued"].mean(axis=1), nan=-np.inf) > threshold)
        row = (f"| {name} | {srf:.0f} | {_fmt(_median_med(d['online_fresh']), 2)} | "
               f"{_fmt(_median_med(d['freerun_fresh']), 2)} | {src:.0f} | "
               f"{_fmt(_median_med(d['online_continued']), 2)} | {_fmt(_median_med(d['freerun_continued']), 2)} |")
        if chosen_set is not None:
            row += (f" {_fmt(float(np.mean(d['online_continued'][chosen_set])), 2)} | "
                    f"{_fmt(float(np.mean(d['freerun_continued'][chosen_set])), 2)} |")
        lines.append(row)
    return lines


def _config_text(cfg) -> str:
    """``"the paper's sets"``, or what differs from them: computed, so a reduced run never claims the paper's."""
    paper = StudyConfig()
    differ = [k for k in ("n_weight_sets", "snr_threshold_db", "gammas", "hidden_values", "max_lag", "start_hidden",
                          "start_lags") if getattr(cfg, k) != getattr(paper, k)]
    return "the paper's sets" if not differ else f"sets other than the paper's ({', '.join(differ)})"


def _robot_text(result: StudyResult) -> str:
    """The robot whose trajectories the study ran on: its name and parameter fingerprint, as the data records it."""
    robot = result.data.robot if result.data is not None else ""
    return robot or "not recorded with the trajectories"


def _report_md(result: StudyResult, figs: dict) -> str:
    cfg = result.config
    n_traj = len(result.data_names)
    n_out = next(iter(result.results.values())).training_snr.shape[-1] if result.results else 0
    L = ["# The 6-PGK NARX study: the paper's optimal-parameter algorithm, reproduced", ""]
    L += [
        "Generated by `cosim study`. The General Algorithm (Steps 0-5) and the Evaluation Algorithm "
        "(Steps 1'-7', 4'', 6'', 7'') of section 3.2 of the 6-PGK paper, run with "
        f"{_config_text(cfg)}: "
        f"{cfg.n_weight_sets} initial weight sets (uniform in [-0.5, 0.5]), SNR_thold = {cfg.snr_threshold_db} dB, "
        f"gamma in {{{', '.join(f'{g:g}' for g in cfg.gammas)}}}, n_h in {{{', '.join(map(str, cfg.hidden_values))}}}"
        f" (from n_h,start = {cfg.start_hidden}), n_Q = 1..{cfg.max_lag}, n_qp = 1..n_Q.",
        "",
        f"Robot: {_robot_text(result)}.",
        "",
        f"Training trajectory: `{result.training_name}`; Step 5 tests: "
        + ", ".join(f"`{n}`" for n in result.data_names if n != result.training_name) + ".",
        "",
        "A run is the on-line estimation and identification algorithm over the whole trajectory: at each sample "
        f"the network estimates the {n_out} motor forces, then makes one back-propagation step with learning rate "
        "gamma (per-sample cost 1/2 ||e||^2 on channels scaled to [-1, 1] by min-max over the "
        f"{_scaling_text(cfg.scaling, n_traj)}). Its SNR (eq. 6) is computed from the estimates "
        "made *before* each update. The free-run SNR is that of the network at the end of the run, simulated with "
        "frozen weights over the same trajectory and fed back its own force estimates. A diverged run "
        "(NaN/inf or weights beyond the limit) counts as a failure.",
        "",
        f"Wall time: {result.timings.get('total', float('nan')):.2f} s in total: Steps 2-4 "
        f"{result.timings.get('steps 2-4', 0):.2f} s, Step 5 {result.timings.get('step 5', 0):.2f} s, baselines "
        f"{result.timings.get('baselines', 0):.2f} s (the Dask cluster start, "
        f"{result.timings.get('startup', 0):.2f} s, "
        f"is part of the first step that computed); tasks computed {result.tasks_computed}, reused from the store "
        f"{result.tasks_reused}.",
        "",
        "## Chosen parameters, beside the paper's",
        "",
        "| hidden layer | gamma | n_h | n_Q | n_qp | paper: gamma | n_h | n_Q | n_qp |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for act, r in result.results.items():
        c, p = r.chosen, PAPER_CHOICES.get(act, {})
        L.append(f"| {_LABEL[act]} | {c['gamma']:g} | {c['n_h']} | {c['n_Q']} | {c['n_qp']} | "
                 f"{p.get('gamma', 'n/a')} | {p.get('n_h', 'n/a')} | {p.get('n_Q', 'n/a')} | {p.get('n_qp', 'n/a')} |")
    for act, r in result.results.items():
        fg, fh = _FIG.get(act, ("", ""))
        tnum = "Table 1" if act == "tanh" else "Table 2"
        pc = PAPER_CHOICES.get(act, {})
        L += ["", f"## {_LABEL[act]}", "",
              f"### Step 2: gamma (cf. {fg})", "", f"![gamma]({figs[(act, 'gamma')]})", ""]
        L += _sweep_md(r.gamma)
        L += ["", f"### Step 3: n_h at gamma = {r.chosen['gamma']:g} (cf. {fh})", "",
              f"![n_h]({figs[(act, 'n_h')]})", ""]
        L += _sweep_md(r.hidden)
        L += ["", f"### Step 4: (n_Q, n_qp) at gamma = {r.chosen['gamma']:g}, n_h = {r.chosen['n_h']} (cf. {tnum})", "",
              "Cells: **this study's success rate [%]** (the paper's value in its own setting: "
              f"n_h = {pc.get('n_h', 'n/a')}, gamma = {pc.get('gamma', 'n/a')}) [median SNR_med on-line].", ""]
        L += _table_md(act, r)
        L += ["", "### Step 5: the chosen network on the other trajectories", "",
              f"Chosen parameters gamma = {r.chosen['gamma']:g}, n_h = {r.chosen['n_h']}, n_Q = {r.chosen['n_Q']}, "
              f"n_qp = {r.chosen['n_qp']}. On the training trajectory its weight sets reach a median SNR_med of "
              f"{_median_med(r.training_snr):.2f} dB on-line ({_median_med(r.training_freerun_snr):.2f} dB free-run); "
              f"the chosen weight set #{r.chosen_set} (best training SNR_med) reaches "
              f"{np.mean(r.training_snr[r.chosen_set]):.2f} dB on-line and "
              f"{np.mean(r.training_freerun_snr[r.chosen_set]):.2f} dB free-run.", "",
              "*Fresh*: the on-line algorithm run on the test trajectory from the initial weight sets (the paper's "
              "Step 5). *Continued*: the network learnt on the training trajectory keeps learning on-line on the test "
              "trajectory. SR = success rate over the weight sets; SNR values are SNR_med [dB], medians over the "
              "weight sets, and for the chosen weight set.", ""]
        L += _step5_md(r.step5, r.chosen_set, cfg.snr_threshold_db)
        if (act, "estimates") in figs:
            L += ["", f"![estimates]({figs[(act, 'estimates')]})"]
        if r.step5_other:
            other = _scaling_text(_other(cfg.scaling), n_traj)
            L += ["", f"The same Step 5 with the scaling fitted on the **{other}** "
                      f"instead of the {_scaling_text(cfg.scaling, n_traj)} (same chosen parameters; the training "
                      "trajectory then gives a median "
                      f"SNR_med of {_median_med(r.training_snr_other):.2f} dB on-line):", ""]
            L += _step5_md(r.step5_other, None, cfg.snr_threshold_db)
    L += ["", "## Baselines on the same data", "",
          "Linear ARX fitted by least squares on the training trajectory with regressors of the same form (eq. 7): "
          "the chosen lags, (n_Q, n_qp) = (1, 1), and (0, 3), three past poses and no forces, a model that runs on "
          "its own (free-run = one-step). Next to them the persistence predictor Qm(k) = Qm(k-1), which needs no "
          "model at all. SNR_med [dB].", "",
          "| model | " + " | ".join(result.data_names) + " |", "|---|" + "---|" * len(result.data_names)]
    for name, rows in result.baselines.items():
        L.append(f"| {name}, one-step | " + " | ".join(_fmt(rows[n]["one_step"], 2) for n in result.data_names) + " |")
        if any(rows[n]["free_run"] is not None for n in result.data_names):
            L.append(f"| {name}, free-run | " + " | ".join(_fmt(rows[n]["free_run"], 2) for n in result.data_names)
                     + " |")
    L += ["", "## How this compares with the paper, honestly", ""]
    L += _discussion(result)
    return "\n".join(L) + "\n"


#: Runs whose SNR_med ends this close to SNR_thold [dB] are counted in the report (marginal successes and failures).
_NEAR_THRESHOLD_DB = 0.1


def _excursion(data, mode: str) -> tuple[int, int, float, str, str]:
    """With the ``mode`` scaling: how many test trajectories have a scaled input outside [-1, 1], and the worst one.

    Returns ``(count, n_tests, largest |scaled input|, its channel, its trajectory)``.
    """
    from cosim.identification.study.algorithm import _scaling

    uo, us, _, _ = _scaling(data, mode)
    tests = [j for j in range(len(data.names)) if j != data.training_index]
    peaks = np.array([np.abs((data.poses[j] - uo) / us).max(axis=0) for j in tests])  # (n_tests, n_in)
    j, c = np.unravel_index(np.argmax(peaks), peaks.shape)
    out = peaks.max(axis=1) > 1.0 + 1e-9  # the envelope's own extremes land on +-1 up to rounding
    return int(out.sum()), len(tests), float(peaks[j, c]), data.input_names[c], data.names[tests[j]]


def _count(step5: dict, key: str, thr: float) -> tuple[int, int, float]:
    meds = [_median_med(d[key]) for d in step5.values()]
    return sum(m >= thr for m in meds), len(meds), min(meds) if meds else float("nan")


def _discussion(result: StudyResult) -> list[str]:
    """The comparison with the paper, every interpreting sentence computed from this run's numbers."""
    out = []
    cfg = result.config
    thr = cfg.snr_threshold_db
    n_traj = len(result.data_names)
    for act, r in result.results.items():
        p = PAPER_CHOICES[act]
        same = all(r.chosen[k] == p[k] for k in p)
        t11 = r.lags.success_rate[0]
        out.append(f"- {_LABEL[act]}: the algorithm chose gamma = {r.chosen['gamma']:g}, n_h = {r.chosen['n_h']}, "
                   f"(n_Q, n_qp) = ({r.chosen['n_Q']}, {r.chosen['n_qp']}); the paper chose gamma = {p['gamma']}, "
                   f"n_h = {p['n_h']}, ({p['n_Q']}, {p['n_qp']}). "
                   f"{'The same choice.' if same else 'A different choice.'} "
                   f"The success rate at (n_Q, n_qp) = (1, 1) is {t11:.0f} % here against "
                   f"{PAPER_TABLES[act][0][0]} % in the paper; the largest success rate of Step 2 is "
                   f"{r.gamma.success_rate.max():.0f} %.")
    for act, r in result.results.items():
        nf, n, mf = _count(r.step5, "online_fresh", thr)
        nc, _, mc = _count(r.step5, "online_continued", thr)
        cs = [float(np.mean(d["online_continued"][r.chosen_set])) for d in r.step5.values()]
        csf = [float(np.mean(d["freerun_continued"][r.chosen_set])) for d in r.step5.values()]
        worse = sum(_median_med(d["online_continued"]) < _median_med(d["online_fresh"]) for d in r.step5.values())
        line = (f"- Step 5, {_LABEL[act]}: the median SNR_med over the weight sets reaches SNR_thold = {thr:g} dB on "
                f"{nf} of {n} test trajectories for fresh runs (lowest {mf:.2f} dB) and on {nc} of {n} when the "
                f"trained network continues on-line (lowest {mc:.2f} dB); continuing gives a lower median than a "
                f"fresh start on {worse} of {n}. The chosen weight set, continuing, reaches "
                f"{min(cs):.2f} .. {max(cs):.2f} dB one-step and {min(csf):.2f} .. {max(csf):.2f} dB free-run.")
        if r.step5_other:
            no, _, _ = _count(r.step5_other, "online_continued", thr)
            nfo, _, _ = _count(r.step5_other, "online_fresh", thr)
            line += (f" With the scaling fitted on the {_scaling_text(_other(cfg.scaling), n_traj)} it is {nfo} of "
                     f"{n} (fresh) and {no} of {n} (continued).")
        out.append(line)
    data = result.data
    scaling_line = ("- Scaling: the paper does not say how the network's channels were scaled. This run fits the "
                    f"min-max scaling on the {_scaling_text(cfg.scaling, n_traj)} and repeats Step 5 with the "
                    f"{_scaling_text(_other(cfg.scaling), n_traj)}.")
    if data is not None and n_traj > 1:
        for mode in (cfg.scaling, _other(cfg.scaling)):
            k, n, peak, chan, traj = _excursion(data, mode)
            scaling_line += (f" With the {_scaling_text(mode, n_traj)}, the scaled inputs of {k} of {n} test "
                             f"trajectories leave [-1, 1] (largest |value| {peak:.2f}, {chan} of `{traj}`).")
    out.append(scaling_line)
    near, runs = 0, 0
    for r in result.results.values():
        for sw in (r.gamma, r.hidden, r.lags):
            med = sw.snr_med[np.isfinite(sw.snr_med)]
            near += int(np.sum(np.abs(med - thr) <= _NEAR_THRESHOLD_DB))
            runs += sw.snr_med.size
    out.append(f"- {near} of the {runs} runs of Steps 2-4 end within {_NEAR_THRESHOLD_DB:g} dB of SNR_thold: less "
               "than that decides their success or failure.")
    out.append(
        "- The paper publishes neither the prototype's masses and geometry nor the trajectory formulas, so the data "
        "here are not the paper's. It also leaves open the scaling of the network's inputs and outputs, the exact "
        "error criterion its MATLAB toolbox minimised per sample, the RBF form and the n_h range of Fig. 5; this "
        "study uses min-max scaling to [-1, 1], E = 1/2 ||e||^2, F(n) = exp(-n^2) and n_h = "
        f"{min(cfg.hidden_values)}..{max(cfg.hidden_values)}.")
    for act, r in result.results.items():
        table = PAPER_TABLES.get(act)
        rows = sorted({v[0] for v in r.lags.values})
        sr = dict(zip([tuple(v) for v in r.lags.values], r.lags.success_rate))
        mean = [float(np.mean([sr[v] for v in sr if v[0] == nq])) for nq in rows]
        paper = [float(np.mean([c for c in table[nq - 1] if c is not None]))
                 for nq in rows if table and nq <= len(table)]
        trend = "falls" if all(np.diff(mean) <= 0) else "does not fall steadily"
        p_trend = "falls" if all(np.diff(paper) <= 0) else "does not fall steadily"
        out.append(f"- Tables 1-2, {_LABEL[act]}: the mean success rate over n_qp for n_Q = "
                   f"{', '.join(map(str, rows))} is {', '.join(f'{v:.0f}' for v in mean)} % here ({trend} with n_Q)"
                   + (f" and {', '.join(f'{v:.0f}' for v in paper)} % in the paper ({p_trend})." if paper else "."))
    pers = result.baselines.get("persistence Qm(k)=Qm(k-1)", {})
    pers_train = pers.get(result.training_name, {}).get("one_step")
    if pers_train is not None:
        arx = [rows[result.training_name]["one_step"] for name, rows in result.baselines.items()
               if name.startswith("ARX") and rows[result.training_name]["one_step"] is not None]
        higher = sum(v > pers_train for v in arx)
        line = (f"- One-step and free-run. With the measured forces of the previous sample among the inputs, the "
                f"persistence predictor Qm(k) = Qm(k-1) reaches {pers_train:.1f} dB on the training trajectory, "
                f"{'above' if pers_train > thr else 'not above'} SNR_thold; {higher} of the {len(arx)} linear ARX "
                "models score higher one-step.")
        for act, r in result.results.items():
            on, fr = _median_med(r.training_snr), _median_med(r.training_freerun_snr)
            line += (f" {_LABEL[act]}: the median on-line SNR_med on the training trajectory is {on:.2f} dB, the "
                     f"free-run SNR_med of the same networks with frozen weights {fr:.2f} dB"
                     f" ({'both above' if fr > thr else 'only the on-line one above' if on > thr else 'neither above'}"
                     " SNR_thold).")
        out.append(line)
    return out


def write_report(result: StudyResult, out_dir) -> Path:
    """Write ``report.md``, the PNG figures, ``summary.json`` and the chosen networks as the folder ``out_dir``.

    The folder is replaced all or nothing (:func:`cosim.io.atomic_output_dir`): an error leaves the previous
    one as it was. Its task store (``tasks/``, :class:`cosim.identification.study.runner.TaskStore`) is
    carried over into the new folder. Returns the path of ``report.md``.
    """
    from cosim.identification.narx import NARX
    from cosim.identification.onnx import export_onnx

    with atomic_output_dir(out_dir, keep=("tasks",)) as tmp:
        figs = _figures(result, tmp)
        (tmp / "report.md").write_text(_report_md(result, figs), encoding="utf-8")
        with open(tmp / "summary.json", "w", encoding="utf-8") as fh:
            json.dump(result.summary(), fh, indent=1, default=float)
        for act, r in result.results.items():
            model = NARX.from_dict(r.chosen_model)
            model.save(tmp / f"chosen_{act}.json")
            export_onnx(model, tmp / f"chosen_{act}.onnx")
    return Path(out_dir) / "report.md"
