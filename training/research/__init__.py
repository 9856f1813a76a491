"""Rules measured against the service's and not adopted: still runnable by ``patchpose eval``, never served.

* :mod:`.aggregation`: median, trimmed, geometric and proximity aggregation of the patches' heatmaps;
* :mod:`.hypotheses`: the ``multi`` pose rule (local maxima per corner, the paper's section 6);
* :mod:`.sampling`: guided sampling and the ground-truth mask oracle;
* :mod:`.subpixel`: the refinement's translation search on a signed distance finer than a pixel;
* :mod:`.refine_settings`: ``name=value`` overrides of the refinement's settings (``--refine-set``).

Each plugs into :class:`service.pipeline.estimator.Components`; the service runs that class's defaults.
"""
