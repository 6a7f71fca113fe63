"""Controllers: PD gains by LQR or pole placement with python-control and the PD block, and the one discrete PID."""

from cosim.control.pd import PDBlock, PDGains, design_pd, linearize_at_home, pd_block
from cosim.control.pid import PIDGains, pid_block, pid_step

__all__ = ["PDGains", "PDBlock", "design_pd", "linearize_at_home", "pd_block", "PIDGains", "pid_step", "pid_block"]
