"""Scenario d: the PAM arm FMU driven by the voltages of its identified inverse NARX11 model.

    python examples/pam_feedforward.py                  # writes out/pam-feedforward/
"""

from cosim.experiments.pam import pam_feedforward

summary = pam_feedforward()
print("RMS tracking error:", summary["tracking_rms_rad"])
