"""patchpose runtime: pose estimation from patch heatmaps (numpy, OpenCV, onnxruntime; never torch)."""

__version__ = "0.1.0"
