"""System identification: the FANN, NARX and ARX estimators, on-line learning, PRBS, metrics, ONNX export, blocks, the paper's study."""
