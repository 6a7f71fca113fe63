"""Scenario d: the ``PAM2_Plant`` FMU tracking a reference with its inverse NARX11 model as feedforward, against PID alone."""

from __future__ import annotations

import numpy as np

from cosim.runtime.blocks import FMUBlock, Port, PythonBlock, TableSource
from cosim.io.outputs import output_dir, write_json, write_markdown
from cosim.runtime.system import System
from cosim.runtime.results import tracking_rms

__all__ = ["pam_feedforward"]


def _pam_pid_block(gains, h: float, limits) -> PythonBlock:
    """The joint PID of :func:`cosim.experiments.pam.pipeline.pid_voltage` as a discrete block; state ``[integral(2), e_prev(2), started]``."""
    from cosim.experiments.pam.pipeline import pid_voltage

    def law(x, u):
        y, y_ref, u_ff = u[0:2], u[3:5], u[6:8]
        e = y_ref - y
        v, integral = pid_voltage(u_ff, e, x[2:4], x[0:2], gains, h, limits, first=x[4] == 0.0)
        return v, np.concatenate([integral, e, [1.0]])

    return PythonBlock(
        "pid", kind="discrete", x0=np.zeros(5),
        outfcn=lambda t, x, u, p: law(x, u)[0], updfcn=lambda t, x, u, p: law(x, u)[1],
        inputs=[Port("y", 3, ("rad", "rad", "N")), Port("y_ref", 3, ("rad", "rad", "N")), Port("u_ff", 2, "V")],
        outputs=[Port("u", 2, "V")])


def pam_feedforward(out=None, *, progress: bool = True, duration: float = 40.0) -> dict:
    """Scenario d: the PAM arm FMU tracking a reference with its inverse NARX11 model as feedforward.

    Three controllers drive the ``PAM2_Plant`` FMU through the master: the identified inverse
    model's voltages alone (open loop, :func:`cosim.experiments.pam.pipeline.scenario_d`), the joint PID alone
    (:class:`cosim.experiments.pam.pipeline.PIDGains`, feedforward held at the neutral 5 V), and feedforward + PID.
    Reports the RMS error between the reached and the reference joint angles of each.
    """
    from cosim.experiments.pam.pipeline import PIDGains, scenario_d
    from fmus.models.pam2 import build_pam2_fmus

    out = output_dir(out, "pam-feedforward")
    sc = scenario_d(duration=duration)
    path = build_pam2_fmus(fmi_versions=(2,))["PAM2_Plant_fmi2"]
    ref = sc.reference
    n = len(ref.t) - 1
    limits = sc.arm.voltage_range
    variants = {"feedforward": (sc.u_ff, None), "pid": (np.full_like(sc.u_ff, 5.0), PIDGains()),
                "feedforward+pid": (sc.u_ff, PIDGains())}
    rms, runs = {}, {}
    for label, (u_ff, gains) in variants.items():
        ff = TableSource("ff", ref.t, {"u": u_ff, "y_ref": ref.y_ref},
                         units={"u": "V", "y_ref": ("rad", "rad", "N")})
        arm = FMUBlock(path, "arm", ports={"u": ["u_1", "u_2"], "y": ["y_1", "y_2", "y_F"]})
        blocks = [ff, arm]
        if gains is None:
            links = [("ff.u", "arm.u")]
        else:
            blocks.append(_pam_pid_block(gains, ref.dt, limits))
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
