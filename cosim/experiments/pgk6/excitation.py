"""``cosim model excitation``: identification-grade excitation of the 6-PGK, optimised and random-multisine, as
trajectory files in the paper's format, with their design, a report and figures.

Both designs (:mod:`cosim.identification.excitation`) share the segments, their centres, harmonics and limits; they
differ in the coefficients: SLSQP on the condition number of the observation matrix of the base parameters, or a
random-phase multisine scaled to the limits (the baseline). Designs are deterministic in their settings, so
:func:`excitation_designs` keeps them in the build cache (``$PGK_COSIM_CACHE/excitation``) keyed by a hash of the
robot and the settings, as the compiled C is: a scenario that needs the excitation pays for the optimisation once.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass, field

import numpy as np

from cosim.identification.excitation import ExcitationDesign, ExcitationLimits, METHODS
from cosim.io import atomic_output_dir, atomic_write_bytes, new_figure, output_path, save_figure, write_json, \
    write_markdown
from cosim.io.plots import PALETTE
from symbolic.conventions import ACC_UNITS, POSE_NAMES, POSE_UNITS, VEL_UNITS

__all__ = ["ExcitationOptions", "excitation_designs", "excitation_trajectories", "write_excitation",
           "TRAJECTORY_NAMES"]

NAME = "excitation"
#: File stem of each method's trajectory.
TRAJECTORY_NAMES = {"optimised": "excitation", "multisine": "multisine"}
_LABELS = {"optimised": "optimised Fourier series", "multisine": "random multisine"}
_CACHE_VERSION = "1"  # bump when a design's computation changes, so that cached designs are not reused


@dataclass(frozen=True)
class ExcitationOptions:
    """Settings of the excitation designs (arguments of :func:`cosim.identification.excitation.design_excitation`).

    ``segments`` periods of ``period`` s with ``harmonics`` harmonics (the highest at ``harmonics / period``
    Hz), joined by rest-to-rest moves of ``transfer_time`` s between their centres, sampled every
    ``sample_time`` s; ``max_iter`` SLSQP iterations per round and ``rounds`` rounds per segment; ``seed`` of the
    random starts (and of the multisine).
    """

    segments: int = 6
    period: float = 10.0
    harmonics: int = 10
    seed: int = 0
    max_iter: int = 15
    rounds: int = 2
    transfer_time: float = 2.0
    sample_time: float = 0.01
    limits: ExcitationLimits = field(default_factory=ExcitationLimits)


def _cache_path(robot, method: str, opts: ExcitationOptions):
    from fmus.codegen import cache_dir

    key = json.dumps({"version": _CACHE_VERSION, "method": method, "robot": robot.params.fingerprint(),
                      "options": asdict(opts)}, sort_keys=True, default=list)
    return cache_dir() / "excitation" / f"{method}-{hashlib.sha256(key.encode()).hexdigest()[:20]}.json"


def excitation_designs(robot, opts: ExcitationOptions | None = None, methods=METHODS, *, regressor=None,
                       cache: bool = True) -> dict[str, ExcitationDesign]:
    """The designs of ``methods`` for ``robot``, from the build cache when it holds them (``cache``)."""
    from cosim.identification.excitation import design_excitation, random_multisine
    from symbolic.pgk6.excitation import BaseRegressor

    opts = ExcitationOptions() if opts is None else opts
    bad = [m for m in methods if m not in METHODS]
    if bad or not methods:
        raise ValueError(f"methods must be a non-empty subset of {list(METHODS)}, got {list(methods)!r}")
    out = {}
    for method in methods:
        path = _cache_path(robot, method, opts)
        if cache and path.is_file():
            try:
                out[method] = ExcitationDesign.from_dict(json.loads(path.read_text()))
                continue
            except (ValueError, KeyError, TypeError):
                pass  # a torn or foreign file: design again
        regressor = BaseRegressor(robot.params) if regressor is None else regressor
        common = dict(segments=opts.segments, period=opts.period, harmonics=opts.harmonics, limits=opts.limits,
                      seed=opts.seed, transfer_time=opts.transfer_time, regressor=regressor)
        if method == "optimised":
            design = design_excitation(robot, max_iter=opts.max_iter, rounds=opts.rounds, **common)
        else:
            design = random_multisine(robot, **common)
        if cache:
            atomic_write_bytes(path, json.dumps(design.to_dict(), indent=1).encode())
        out[method] = design
    return out


def excitation_trajectories(robot, designs: dict, sample_time: float = 0.01) -> dict:
    """Method -> :class:`symbolic.pgk6.trajectories.Trajectory` named by :data:`TRAJECTORY_NAMES`."""
    from cosim.identification.excitation import excitation_trajectory

    return {m: excitation_trajectory(robot, d, TRAJECTORY_NAMES[m], sample_time=sample_time) for m, d in designs.items()}


def _coverage(traj, tests) -> dict:
    """Per pose, velocity and acceleration coordinate: the excitation's range and the test trajectories' range."""
    out = {}
    for what, attr, units in (("pose", "pose", POSE_UNITS), ("vel", "vel", VEL_UNITS), ("acc", "acc", None)):
        a = getattr(traj, attr)
        b = np.vstack([getattr(t, attr) for t in tests])
        out[what] = {"excitation": [a.min(0).tolist(), a.max(0).tolist()],
                     "tests": [b.min(0).tolist(), b.max(0).tolist()],
                     "inside": bool(np.all(b.min(0) >= a.min(0) - 1e-12) and np.all(b.max(0) <= a.max(0) + 1e-12))}
    return out


def write_excitation(out=None, *, robot=None, options: ExcitationOptions | None = None, plots: bool = True,
                     cache: bool = True) -> dict:
    """Design both excitations and write them, all or nothing, into ``out`` (default ``out/excitation``).

    Files: ``excitation.csv`` (optimised) and ``multisine.csv`` in the format of the paper's trajectories
    (:mod:`cosim.io.trajectories`: ``cosim identify`` and the scenarios read them), ``trajectories.npz``,
    ``design.json`` (coefficients, condition numbers, margins), ``report.md`` and, with ``plots``,
    ``excitation_pose.png`` and ``excitation_coverage.png``.

    Returns
    -------
    dict
        The summary written to ``design.json``.
    """
    from cosim.experiments.pgk6.wiring import default_robot
    from cosim.io.trajectories import write_trajectories
    from symbolic.pgk6.trajectories import TRAINING_INDEX, paper_trajectories

    robot = default_robot(robot)
    opts = ExcitationOptions() if options is None else options
    designs = excitation_designs(robot, opts, cache=cache)
    trajs = excitation_trajectories(robot, designs, opts.sample_time)
    paper = paper_trajectories(robot)
    tests = [t for k, t in enumerate(paper) if k != TRAINING_INDEX]
    from symbolic.pgk6.excitation import BaseRegressor

    reg = BaseRegressor(robot.params)
    summary = {"robot": robot.params.name, "options": asdict(opts), "files": {},
               "designs": {m: d.to_dict() for m, d in designs.items()},
               "coverage": {m: _coverage(t, tests) for m, t in trajs.items()},
               "paper_condition": {t.name: reg.condition(t.pose[::20], t.vel[::20], t.acc[::20]) for t in paper}}
    out = output_path(out, NAME)
    with atomic_output_dir(out) as tmp:
        files = write_trajectories(list(trajs.values()), tmp)
        summary["files"] = sorted(p.name for p in files)
        write_json(tmp / "design.json", summary)
        if plots:
            _plot_pose(trajs, tmp)
            _plot_coverage(trajs, tests, tmp)
        write_markdown(tmp / "report.md", "Identification-grade excitation of the 6-PGK", _report(summary, trajs))
    return summary


def _report(s: dict, trajs: dict) -> list[str]:
    d = s["designs"]
    o = s["options"]
    lines = [f"Robot {s['robot']!r}: {o['segments']} segments of {o['period']:g} s, harmonics 1..{o['harmonics']} "
             f"(up to {o['harmonics'] / o['period']:g} Hz), rest-to-rest moves of {o['transfer_time']:g} s between "
             f"their centres, sampled every {o['sample_time'] * 1e3:g} ms.", "",
             "Condition number of the observation matrix of the base parameters (columns scaled to unit norm; "
             "lower is better):", "", "| trajectory | all segments | per segment (min / max) | duration [s] |",
             "|---|---:|---:|---:|"]
    for m, dd in d.items():
        seg = dd["segment_conditions"]
        lines.append(f"| {trajs[m].name} ({m}) | {dd['condition']:.1f} | {min(seg):.1f} / {max(seg):.1f} | "
                     f"{dd['duration_s']:g} |")
    for name, c in s["paper_condition"].items():
        lines.append(f"| {name} (the paper's) | {c:.1f} | | 20 |")
    best = min(d, key=lambda m: d[m]["condition"])
    ratio = d["multisine"]["condition"] / d["optimised"]["condition"] if {"multisine", "optimised"} <= set(d) else None
    lines += ["", f"Lowest condition number: {trajs[best].name} ({best})"
              + (f"; the multisine's is {ratio:.2f} times the optimised one's." if ratio else ".")]
    lines += ["", f"Base parameters ({len(d[best]['base_parameters'])}): {', '.join(d[best]['base_parameters'])}.", "",
              "Smallest normalised margin to each limit over all segments (0 = at the limit):", "",
              "| trajectory | " + " | ".join(d[best]["min_margins"]) + " |",
              "|---|" + "---:|" * len(d[best]["min_margins"])]
    for m, dd in d.items():
        lines.append(f"| {trajs[m].name} | " + " | ".join(f"{v:.3f}" for v in dd["min_margins"].values()) + " |")
    lines += ["", "Coverage of the paper's five test trajectories (is every test value inside the excitation's "
              "range?):", "", "| trajectory | pose | velocity | acceleration |", "|---|---|---|---|"]
    for m, cov in s["coverage"].items():
        lines.append(f"| {trajs[m].name} | " + " | ".join("yes" if cov[k]["inside"] else "no"
                                                         for k in ("pose", "vel", "acc")) + " |")
    for m, dd in d.items():
        for note in dd["notes"]:
            lines.append(f"- {trajs[m].name}: {note}")
    return lines


def _plot_pose(trajs: dict, out) -> None:
    fig, axes = new_figure(3, 2, figsize=(11, 8), sharex=True)
    for j, ax in enumerate(axes.T.ravel()):
        for k, (m, tr) in enumerate(trajs.items()):
            ax.plot(tr.t, tr.pose[:, j], color=PALETTE[5 if k == 0 else 6], lw=0.8,
                    label=f"{tr.name}.csv ({_LABELS[m]})")
        ax.set_ylabel(f"{POSE_NAMES[j]} [{POSE_UNITS[j]}]")
        ax.grid(alpha=0.3)
    for ax in axes[-1]:
        ax.set_xlabel("t [s]")
    axes[0, 0].legend(fontsize=7)
    fig.suptitle("Excitation trajectories: pose coordinates")
    fig.tight_layout()
    save_figure(fig, out / "excitation_pose.png", dpi=110)


def _plot_coverage(trajs: dict, tests, out) -> None:
    """Per coordinate: the range of each excitation and of the paper's test trajectories, pose / vel / acc."""
    fig, axes = new_figure(1, 3, figsize=(13, 4))
    for ax, (what, units, label) in zip(axes, (("pose", POSE_UNITS, "pose"), ("vel", VEL_UNITS, "velocity"),
                                               ("acc", ACC_UNITS, "acceleration"))):
        centres = np.arange(6)
        series = [(f"{tr.name}.csv ({_LABELS[m]})", getattr(tr, what), PALETTE[5 if k == 0 else 6])
                  for k, (m, tr) in enumerate(trajs.items())]
        series.append(("paper's test trajectories", np.vstack([getattr(t, what) for t in tests]), PALETTE[0]))
        width = 0.8 / len(series)
        for i, (name, a, colour) in enumerate(series):
            lo, hi = a.min(0), a.max(0)
            ax.bar(centres + (i - (len(series) - 1) / 2) * width, hi - lo, width, bottom=lo, color=colour,
                   alpha=0.7, label=name)
        every = np.vstack([a for _, a, _ in series])
        pad = 0.05 * (every.max() - every.min())
        ax.set_ylim(every.min() - pad, every.max() + pad)  # bars with a bottom are not autoscaled from it
        ax.set_xticks(centres, [f"{n}\n[{u}]" for n, u in zip(POSE_NAMES, units)], fontsize=7)
        ax.set_ylabel(f"{label} range (per coordinate's unit)")
        ax.set_title(f"{label}: min to max")
        ax.grid(alpha=0.3, axis="y")
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    save_figure(fig, out / "excitation_coverage.png", dpi=110)
