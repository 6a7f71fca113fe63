"""The PAM arm of seed 001 by stage: the PRBS experiment, the inverse NARX11 identification, its report, and scenario d."""

from cosim.experiments.pam.experiment import (DATA_COLUMNS, SAMPLING_PERIOD, PAMExperiment, SensorNoise, inverse_data,
                                              load_experiment, plot_experiment, run_experiment, save_experiment)
from cosim.experiments.pam.identification import (TRAIN_WINDOW, VALIDATION_WINDOW, PAMIdentification, evaluate,
                                                  identify)
from cosim.experiments.pam.report import (PAPER_MAX_ERROR, PAPER_MSSE, PAPER_WEIGHTS, rescore, summary_lines,
                                          weights_table, write_report)
from cosim.experiments.pam.scenario import (PID_GAINS, PAMReference, PAMScenario, feedforward, pam_feedforward,
                                            pam_reference, scenario_d)

__all__ = ["SAMPLING_PERIOD", "DATA_COLUMNS", "SensorNoise", "PAMExperiment", "run_experiment", "save_experiment",
           "load_experiment", "inverse_data", "plot_experiment", "TRAIN_WINDOW", "VALIDATION_WINDOW",
           "PAMIdentification", "identify", "evaluate", "PAPER_MSSE", "PAPER_MAX_ERROR", "PAPER_WEIGHTS",
           "weights_table", "write_report", "rescore", "summary_lines", "PID_GAINS", "PAMReference", "pam_reference",
           "feedforward", "PAMScenario", "scenario_d", "pam_feedforward"]
