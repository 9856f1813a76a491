"""The estimator as a pipeline of named stages, each a module with one typed input and output.

``detect`` (:mod:`.detect`) -> ``propose`` (:mod:`.propose`) -> ``rescale`` (:mod:`.rescale`) -> ``refine``
(:mod:`.refine`), composed by :meth:`.estimator.PoseEstimator.estimate`; :mod:`.config` holds the one
configuration with its named presets (``paper``, ``default``), :mod:`.types` the values that flow between the
stages, :mod:`.timing` the one timer every stage records into.
"""
