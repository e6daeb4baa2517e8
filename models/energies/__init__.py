"""Raw-space guidance energies of Supp. S2.5 (batched, differentiable PyTorch).

Each energy is a pure function returning one value per clip (B,); weights are applied once,
in :func:`total_energy`. Module by role:

    config               EnergyConfig (all constants of S14–S52)
    normalization        s_3D, scale guards, active-element means, ν(k)    (S1, S2.5.1)
    gates                time / path / quality gates, SG_7, λ^2D           (S14–S19)
    polyline             soft polyline distance                             (S20, S21)
    keyframe_trajectory  E_key^2D, E_key^3D, E_tr^2D, E_tr^3D               (S22–S25)
    interaction          ψ_δ, E_cnt, E_sp, pair / surface gaps, CTMC gate  (S26–S29, S45)
    body                 capsule radii, sole points of the feet, the floor (S30–S32)
    sdf, penetration     ground / object-grid / capsule SDFs, E_pen        (S30)
    physics              E_foot, E_gnd, E_sm                               (S31–S33)
    targets              GuidanceTargets from storyboards + object table
    terms                every term of a decoded motion, per-frame CTMC features
    ground_truth         each energy on ground truth vs noisy copies (diagnostics)
    weights, guidance    λ_r(t), the total, u_raw                          (S50–S52, S36)
"""

from sketch2colab.models.energies.body import (
    BONE_RADII, HEEL_HEIGHT_FRACTIONS, JOINT_RADII, TOE_HEIGHT_FRACTIONS, floor_depth,
    heel_heights, sole_heights, toe_heights,
)
from sketch2colab.models.energies.config import DEFAULT_CONFIG, EnergyConfig
from sketch2colab.models.energies.gates import (
    keyframe_quality_gate, keyframe_weights_2d, path_gate, savgol_smooth, time_gate,
    trajectory_quality_gate, trajectory_weights_2d,
)
from sketch2colab.models.energies.guidance import (
    clip_per_clip_norm, exact_vjp, raw_guidance,
)
from sketch2colab.models.energies.interaction import (
    CTMC_STATES, contact_distances, contact_energy, ctmc_contact_gate, gate_parameter, huber,
    joint_anchor_distances, joint_joint_distances, joint_surface_distances, spacing_distances,
    spacing_energy,
)
from sketch2colab.models.energies.keyframe_trajectory import (
    gather_keyframe_joints, gather_trajectory_joints, keyframe_energy_2d, keyframe_energy_3d,
    trajectory_activity, trajectory_energy_2d, trajectory_energy_3d,
)
from sketch2colab.models.energies.normalization import (
    active_mean, guard_scale, keyframe_frame_index, safe_norm, scale_3d,
)
from sketch2colab.models.energies.penetration import penetration_energy, sample_object_surface
from sketch2colab.models.energies.physics import (
    FOOT_CONTACT_JOINTS, foot_skating_energy, ground_energy, smoothness_energy, stance_mask,
)
from sketch2colab.models.energies.polyline import point_segment_distances, soft_polyline_distance
from sketch2colab.models.energies.sdf import (
    SDFGrid, body_gaps, capsule_axis_samples, capsule_body_sdf, capsule_sample_radii, ground_sdf,
    grid_sdf, object_sdf, sdf_grids_from_records, world_to_object,
)
from sketch2colab.models.energies.sketch_plane import project_clip_points
from sketch2colab.models.energies.targets import (
    DEFAULT_TARGET_CONFIG, GuidanceTargets, TargetConfig, build_guidance_targets, contact_windows,
    without_perturbations,
)
from sketch2colab.models.energies.terms import energy_terms, frame_features
from sketch2colab.models.energies.weights import TERM_NAMES, TimeWeights, time_weights, total_energy

__all__ = [
    "BONE_RADII", "CTMC_STATES", "DEFAULT_CONFIG", "DEFAULT_TARGET_CONFIG", "EnergyConfig",
    "FOOT_CONTACT_JOINTS", "GuidanceTargets", "HEEL_HEIGHT_FRACTIONS", "JOINT_RADII", "SDFGrid",
    "TERM_NAMES", "TOE_HEIGHT_FRACTIONS", "TargetConfig", "TimeWeights", "active_mean", "body_gaps", "build_guidance_targets",
    "capsule_axis_samples", "capsule_body_sdf", "capsule_sample_radii", "clip_per_clip_norm",
    "contact_distances", "contact_energy", "contact_windows", "ctmc_contact_gate",
    "energy_terms", "exact_vjp", "floor_depth", "foot_skating_energy", "frame_features", "gate_parameter",
    "gather_keyframe_joints", "gather_trajectory_joints", "grid_sdf", "ground_energy",
    "ground_sdf", "guard_scale", "heel_heights", "huber", "joint_anchor_distances",
    "joint_joint_distances", "joint_surface_distances", "keyframe_energy_2d",
    "keyframe_energy_3d", "keyframe_frame_index", "keyframe_quality_gate",
    "keyframe_weights_2d", "object_sdf", "path_gate", "penetration_energy",
    "point_segment_distances", "project_clip_points", "raw_guidance", "safe_norm",
    "sample_object_surface", "savgol_smooth", "scale_3d", "sdf_grids_from_records",
    "smoothness_energy", "soft_polyline_distance", "sole_heights", "spacing_distances",
    "spacing_energy", "stance_mask", "time_gate", "time_weights", "toe_heights", "total_energy",
    "trajectory_activity", "trajectory_energy_2d", "trajectory_energy_3d",
    "trajectory_quality_gate", "trajectory_weights_2d", "without_perturbations",
    "world_to_object",
]
