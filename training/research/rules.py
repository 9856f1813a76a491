"""Which rules measured and not adopted an evaluation runs instead of the service's, by name.

:class:`ResearchRules` names them (``patchpose eval --aggregation --pose-rule --sampling --refine-set
warp_subpixel=N``, ``patchpose calibrate --aggregation``); :meth:`ResearchRules.components` builds the
:class:`service.pipeline.estimator.Components` that run them. Its defaults are the service's own components.
"""

from __future__ import annotations

from dataclasses import dataclass

from service.pipeline.estimator import Components
from service.pipeline.propose import GlobalMaxima, PatchSampler, PoseRuleFactory, UniformSampler
from service.refinement.score import DistanceField, signed_distance
from training.research.aggregation import AGGREGATIONS, get_aggregation
from training.research.hypotheses import MultiHypotheses, check_hypothesis_params
from training.research.sampling import GuidedSampler
from training.research.subpixel import subpixel_distance_field

POSE_RULES = ("global", "multi")
"""``"global"``: each corner's global maximum (the service's); ``"multi"``: :class:`MultiHypotheses`."""

SAMPLING_RULES = ("uniform", "guided")
"""``"uniform"``: the service's; ``"guided"``: :class:`training.research.sampling.GuidedSampler`."""


@dataclass(frozen=True)
class ResearchRules:
    """The rules of one evaluation by name (module docstring); ``ValueError`` for an unknown name or bad setting."""

    aggregation: str = "mean"
    pose_rule: str = "global"
    max_hypotheses: int = 3
    hypothesis_min_ratio: float = 0.3
    hypothesis_nms_cells: int = 2
    sampling: str = "uniform"
    guided_keep_fraction: float = 0.5
    warp_subpixel: int = 1

    def __post_init__(self) -> None:
        get_aggregation(self.aggregation)
        if self.pose_rule not in POSE_RULES:
            raise ValueError(f"unknown pose rule {self.pose_rule!r}; known: {list(POSE_RULES)}")
        if self.sampling not in SAMPLING_RULES:
            raise ValueError(f"unknown sampling rule {self.sampling!r}; known: {list(SAMPLING_RULES)}")
        check_hypothesis_params(self.max_hypotheses, self.hypothesis_min_ratio, self.hypothesis_nms_cells)
        if not 0.0 < self.guided_keep_fraction <= 1.0:
            raise ValueError(f"guided_keep_fraction must lie in (0, 1], got {self.guided_keep_fraction}")
        if self.warp_subpixel < 1:
            raise ValueError(f"warp_subpixel must be at least 1, got {self.warp_subpixel}")

    def components(self) -> Components:
        """The pipeline's components that run these rules."""
        pose_rule: PoseRuleFactory = GlobalMaxima
        if self.pose_rule == "multi":
            pose_rule = MultiHypotheses.factory(
                self.max_hypotheses, self.hypothesis_min_ratio, self.hypothesis_nms_cells
            )
        sampler: PatchSampler = UniformSampler()
        if self.sampling == "guided":
            sampler = GuidedSampler(self.guided_keep_fraction)
        distance: DistanceField = signed_distance
        if self.warp_subpixel > 1:
            distance = subpixel_distance_field(self.warp_subpixel)
        return Components(AGGREGATIONS[self.aggregation], sampler, pose_rule, distance)
