"""The PAM arm of seed 001: the identification pipeline (:mod:`~cosim.experiments.pam.pipeline`) and scenario d."""
