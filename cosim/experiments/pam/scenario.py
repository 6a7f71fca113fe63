"""Scenario d: the ``PAM2_Plant`` FMU tracking a reference with its inverse NARX11 model as feedforward, against PID alone."""

from __future__ import annotations

import numpy as np

from cosim.control.pid import pid_block
from cosim.runtime.blocks import FMUBlock, TableSource
from cosim.io.outputs import output_dir, write_json, write_markdown
from cosim.runtime.system import System
from cosim.runtime.results import tracking_rms
from symbolic.pam2 import INPUT_NAMES, INPUT_UNITS, OUTPUT_NAMES, OUTPUT_UNITS

__all__ = ["pam_feedforward"]

#: The arm's sensors y_1, y_2 (joint angles) and y_F (force); the PID acts on the two angles.
_SENSORS, _SENSOR_UNITS = OUTPUT_NAMES[:3], OUTPUT_UNITS[:3]


def pam_feedforward(out=None, *, progress: bool = True, duration: float = 40.0) -> dict:
    """Scenario d: the PAM arm FMU tracking a reference with its inverse NARX11 model as feedforward.

    Three controllers drive the ``PAM2_Plant`` FMU through the master: the identified inverse
    model's voltages alone (open loop, :func:`cosim.experiments.pam.pipeline.scenario_d`), the joint PID alone
    (:data:`cosim.experiments.pam.pipeline.PID_GAINS`, feedforward held at the neutral 5 V), and feedforward + PID.
    Reports the RMS error between the reached and the reference joint angles of each.
    """
    from cosim.experiments.pam.pipeline import PID_GAINS, scenario_d
    from fmus.models.pam2 import build_pam2_fmus

    out = output_dir(out, "pam-feedforward")
    sc = scenario_d(duration=duration)
    path = build_pam2_fmus(fmi_versions=(2,))["PAM2_Plant_fmi2"]
    ref = sc.reference
    n = len(ref.t) - 1
    limits = sc.arm.voltage_range
    variants = {"feedforward": (sc.u_ff, None), "pid": (np.full_like(sc.u_ff, 5.0), PID_GAINS),
                "feedforward+pid": (sc.u_ff, PID_GAINS)}
    rms, runs = {}, {}
    for label, (u_ff, gains) in variants.items():
        ff = TableSource("ff", ref.t, {"u": u_ff, "y_ref": ref.y_ref},
                         units={"u": "V", "y_ref": _SENSOR_UNITS})
        arm = FMUBlock(path, "arm", ports={"u": list(INPUT_NAMES), "y": list(_SENSORS)})
        blocks = [ff, arm]
        if gains is None:
            links = [("ff.u", "arm.u")]
        else:
            blocks.append(pid_block("pid", gains, ref.dt, limits, measured_units=_SENSOR_UNITS,
                                    output_unit=INPUT_UNITS[0]))
            links = [("arm.y", "pid.y"), ("ff.y_ref", "pid.y_ref"), ("ff.u", "pid.u_ff"), ("pid.u", "arm.u")]
        # Jacobi: the voltage of t_k is held over [t_k, t_k+1) (Gauss-Seidel would hand the arm u_ff[k+1])
        res = System(blocks, links).run(t_end=n * ref.dt, h=ref.dt, method="jacobi", progress=progress,
                                        record=["ff.y_ref", "arm.y", "arm.u"])
        res.to_csv(out / f"pam_{label.replace('+', '_')}.csv")
        rms[label] = tracking_rms(res["ff.y_ref"][:, :2], res["arm.y"][:, :2])
        runs[label] = res
    summary = {"scenario": "pam-feedforward", "tracking_rms_rad": {k: v.tolist() for k, v in rms.items()},
               "reference_span_rad": np.ptp(ref.y_ref[:, :2], axis=0).tolist(),
               "run": runs["feedforward+pid"].summary()}
    runs["feedforward+pid"].plot(out / "pam_feedforward.png", ["arm.y", "arm.u"], reference=["ff.y_ref", None],
                                 title="PAM arm: inverse NARX11 feedforward + PID (dashed: reference)")
    write_json(out / "summary.json", summary)
    write_markdown(out / "summary.md", "Scenario d: PAM arm with inverse NARX11 feedforward",
              ["RMS tracking error of joints 1, 2 [rad] (reference span "
               f"{', '.join(f'{v:.3f}' for v in summary['reference_span_rad'])} rad):", "",
               "| controller | joint 1 | joint 2 |", "|---|---|---|"]
              + [f"| {k} | {v[0]:.4f} | {v[1]:.4f} |" for k, v in rms.items()])
    return summary
