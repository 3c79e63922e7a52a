"""NAVSIM PDM score (v1 PDMS) and extended PDM score (v2 EPDMS), reimplemented on the scene schema."""

from .scenario import PDMScenario, Tracks
from .scorer import PDMResult, PDMScorer, mean_scores, score_many
from .two_stage import TwoStageMapping, parse_mappings, share_pair_comfort, two_stage_scores

# PDMSMetric (torch) lives in .metric so that scoring workers never import torch.

__all__ = [
    "PDMScenario",
    "Tracks",
    "PDMResult",
    "PDMScorer",
    "mean_scores",
    "score_many",
    "TwoStageMapping",
    "parse_mappings",
    "share_pair_comfort",
    "two_stage_scores",
]
