"""Holistic baselines of the benchmark (paper section 5.3): BB8 and CPM reimplementations.

Both see the whole object region (resized to ``input_size``) and train on the same BOP data as the patch
network (:class:`training.patches.FramePool`); they export to ONNX with self-describing metadata
(``family`` ``holistic-corners`` / ``holistic-heatmap``) and run through
:class:`training.baselines.runtime.HolisticEstimator` (:mod:`.runtime`) and ``patchpose eval``.
"""
