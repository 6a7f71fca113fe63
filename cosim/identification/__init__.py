"""System identification: the FANN, NARX and ARX estimators, on-line learning, PRBS, metrics, ONNX export and the
streaming wrapper, blocks, the identify workflow, the paper's study."""
