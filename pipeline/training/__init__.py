"""Training: the nearest-neighbour deformer (a scikit-learn estimator), `clothgen train`, its report and ONNX export."""
