"""Evaluation metrics and protocols of Supp. S4.5 (after Sketch2Anim [13] and OmniControl [11]).

Modules by role: :mod:`.control` (Key-3D/2D, Traj-3D/2D, failure rates), :mod:`.physics`
(foot-skate ratio), :mod:`.objects` (ObjPos-3D, Anchor-Err, Penetration S56), :mod:`.contact`
(Contact F1, ECE, Brier), :mod:`.distribution` (FID, R-Precision, MM Dist, Diversity,
MultiModality), :mod:`.protocols` (Average and Cross) and :mod:`.aggregate` (per clip -> test set).
"""

from sketch2colab.models.metrics.aggregate import masked_mean, mean_over_clips, summarize
from sketch2colab.models.metrics.contact import (
    ReliabilityBins, brier_score, contact_f1, contact_f1_pooled, expected_calibration_error,
    reliability_bins,
)
from sketch2colab.models.metrics.control import (
    FAILURE_THRESHOLDS_M, Error2D, failure_rates, gather_keyframes, keypose_error_2d,
    keypose_error_3d, project_joints, trajectory_error_2d, trajectory_error_3d,
)
from sketch2colab.models.metrics.distribution import (
    Alignment, diversity, embedding_statistics, euclidean_distance_matrix, fid, frechet_distance,
    multimodality, text_motion_alignment, trace_sqrt_product,
)
from sketch2colab.models.metrics.objects import (
    anchor_error, object_position_error, penetration, penetration_from_motion,
)
from sketch2colab.models.metrics.physics import foot_skate_energy, foot_skate_ratio, moving_average
from sketch2colab.models.metrics.protocols import (
    CROSS_SUBSETS, ProtocolMasks, average_protocol, cross_joint_mask, cross_protocol, cross_storyboard, cross_subset,
    trajectory_constraint_mask,
)

__all__ = [
    "Alignment", "CROSS_SUBSETS", "Error2D", "FAILURE_THRESHOLDS_M", "ProtocolMasks",
    "ReliabilityBins", "anchor_error", "average_protocol", "brier_score", "contact_f1",
    "contact_f1_pooled", "cross_joint_mask", "cross_protocol", "cross_storyboard", "cross_subset", "diversity",
    "embedding_statistics", "euclidean_distance_matrix", "expected_calibration_error",
    "failure_rates", "fid", "foot_skate_energy", "foot_skate_ratio", "frechet_distance", "gather_keyframes",
    "keypose_error_2d", "keypose_error_3d", "masked_mean", "mean_over_clips",
    "moving_average", "multimodality", "object_position_error", "penetration", "penetration_from_motion",
    "project_joints",
    "reliability_bins", "summarize", "text_motion_alignment", "trace_sqrt_product",
    "trajectory_constraint_mask", "trajectory_error_2d", "trajectory_error_3d",
]
