"""Controllers: PD gains by LQR or pole placement with python-control, and the PD block with feedforward."""

from cosim.control.pd import PDBlock, PDGains, design_pd, linearize_at_home, pd_block

__all__ = ["PDGains", "PDBlock", "design_pd", "linearize_at_home", "pd_block"]
