"""System identification: the FANN, NARX and ARX estimators, on-line learning, PRBS, metrics, ONNX export and the
streaming wrapper, blocks, the identify workflow, the paper's study; and for the 6-PGK's inverse dynamics the excitation
design, the NARX on the physical regressor, the hybrid (physics + NARX residual) model and the inverse model that
keeps learning in the loop."""
