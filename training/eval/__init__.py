"""``patchpose eval``: the service's estimators run on a BOP split and scored per ground-truth instance.

Modules, each depending only on those listed before it:

* :mod:`~training.eval.errors`: :class:`~training.eval.errors.EvaluationError`.
* :mod:`~training.eval.config`: :class:`~training.eval.config.EvalConfig`, what one evaluation runs.
* :mod:`~training.eval.results_csv`: the BOP results file ``results.csv``.
* :mod:`~training.eval.estimators`: the estimators under evaluation (:class:`~training.eval.estimators.EvalModel`)
  and how they are loaded from ``models/<name>/model.onnx``.
* :mod:`~training.eval.vsd`: depth renders of the dataset's models and each frame's VSD errors (BOP 2019).
* :mod:`~training.eval.scoring`: the errors of one pose against one ground-truth instance (the paper's and BOP
  2019's, :mod:`training.bop19`), and the matching of a frame's poses to its instances.
* :mod:`~training.eval.stats`: summaries of instance results, their occlusion breakdown and accuracy curves.
* :mod:`~training.eval.calibration`: how well the pose score predicts correctness (reliability, ROC AUC).
* :mod:`~training.eval.report`: ``metrics.json`` and ``curves.json``, and the files of one evaluation.
* :mod:`~training.eval.run`: the frame loop.
* :mod:`~training.eval.cli`: the ``patchpose eval`` command; its docstring describes the outputs.
"""
