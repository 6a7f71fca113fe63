"""Scenario b: the PGK6_Plant FMU under PD control while the identifier learns the inverse model on-line.

    python examples/online_identification.py            # writes out/online-identification/
"""

from cosim.experiments.pgk6 import IdentificationOptions, online_identification

summary = online_identification(options=IdentificationOptions(passes=3))
print(f"SNR_med of the on-line estimates, last pass: {summary['snr_med_last_pass_db']:.1f} dB")
print("model written to out/online-identification/model.onnx")
