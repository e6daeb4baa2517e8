"""Guidance targets: every energy's storyboard-side input, batched (Supp. S2.5; Algorithm S1).

:func:`build_guidance_targets` turns storyboards and the object table into one padded,
masked :class:`GuidanceTargets`, using only what a storyboard carries (no ground-truth
motion), so the guided sampler and the tests build their targets the same way:

* keyframes: locations k, 2D keyposes K_2D with their visibility (χ), the 3D targets K_3D
  as the default proxies K̂_3D;
* trajectories: the drawn strokes as one polyline each (a break between strokes is an
  invalid segment), active intervals, the 3D targets ``points_3d`` as the default T̂_3D;
* camera, s_2D, s_3D as stored;
* objects: SDF grid, surface samples of the decimated mesh (seeded by the object's name),
  support anchors (the box corners on the mesh's base, its lowest canonical height: the
  object table's meshes are upright in their canonical frame);
* interaction pairs designated from ``Storyboard.events`` (:mod:`storyboard.keyframes`):
  hand h, w is in intended contact between its ``contact_onset`` and ``contact_offset``
  events (an offset with no onset before it: since frame 0). In a clip with an object these
  are hand–object contact pairs (E_cnt); the storyboard does not say which object, so with
  several the nearest counts. In a clip without objects they are person–person contacts
  (``storyboard.events``: hand to hand, recorded under human 0's wrist, and hand to the
  other's body, under the toucher's wrist), which designate no contact pair (the storyboard
  does not say which part is touched) but switch spacing off. Spacing pairs: every joint of
  each person against the other bodies, active outside the person's own intended hand
  contact and, without objects, outside every person–person contact window (all joints of
  both people: a hug or a tap brings arms and trunks together, and S2.5.4 designates
  spacing pairs "to discourage premature crowding *before* intended contact"; inside the
  window E_pen still keeps the bodies from interpenetrating).

:meth:`GuidanceTargets.with_lifted` swaps in the lifted proxies the alignment encoders give
at sampling time. Shapes: B clips, K keyframes, H humans, Jt trajectories per human, V / L
polyline vertices, O objects, P surface samples, K_o anchors, N frames; padding is False in
every mask.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Mapping, Sequence

import numpy as np
import torch

from sketch2colab.datasets.errors import InputFormatError
from sketch2colab.datasets.object_table import ObjectRecord
from sketch2colab.datasets.shard_folder import clip_seed
from sketch2colab.datasets.skeleton import NUM_JOINTS, TRAJECTORY_JOINTS, WRISTS
from sketch2colab.models.energies.penetration import sample_object_surface
from sketch2colab.models.energies.sdf import SDFGrid, sdf_grids_from_records
from sketch2colab.storyboard import scales
from sketch2colab.storyboard.types import Event, Storyboard

_BOX_CORNERS = 8  # datasets/anchors.py: 8 oriented-box corners, then the 2 handles


@dataclass(frozen=True)
class TargetConfig:
    """How the object side of the targets is sampled.

    Attributes:
        surface_samples: P, surface points per object (from the decimated mesh).
        seed: global seed of the surface samples; each object's are drawn with
            ``clip_seed(seed, name)``, so an object has the same samples in every batch.
        support_tolerance: box corners within this (metres) of the mesh's lowest canonical
            height are the object's support anchors.
    """

    surface_samples: int = 256
    seed: int = 0
    support_tolerance: float = 1e-3

    def __post_init__(self) -> None:
        if self.surface_samples < 1:
            raise ValueError(f"surface_samples must be >= 1, got {self.surface_samples}")
        if not self.support_tolerance >= 0:
            raise ValueError(f"support_tolerance must be >= 0, got {self.support_tolerance!r}")


DEFAULT_TARGET_CONFIG = TargetConfig()


@dataclass(frozen=True)
class GuidanceTargets:
    """The storyboard side of every guidance energy, batched (shapes in the module docstring).

    Attributes:
        num_frames: N.
        camera_model: the batch's camera model (a key of ``storyboard.camera.PROJECTIONS``).
        human_mask: (B, H) bool, real humans.
        locations: (B, K) keyframe locations k ∈ [0, N]; keyframe_mask (B, K) bool.
        keyposes_2d: (B, K, H, 22, 2) pixels; keypose_mask (B, K, H, 22) bool χ (visible).
        keyposes_3d: (B, K, H, 22, 3) metres, the 3D proxies K̂_3D.
        intrinsics: (B, 3, 3); world_to_camera: (B, 4, 4).
        s_2d: (B,) pixels; s_3d: (B,) metres.
        trajectory_joints: (B, H, Jt) int64; trajectory_mask (B, H, Jt) bool.
        intervals: (B, H, Jt, 2) [n_beg, n_end], 0-based inclusive frames.
        polylines_2d: (B, H, Jt, V, 2) pixels; segments_2d (B, H, Jt, V − 1) bool.
        paths_3d: (B, H, Jt, L, 3) metres, the 3D proxies T̂_3D; segments_3d (B, H, Jt, L − 1).
        lift_slot: (B, H, Jt) int64 slot h · len(TRAJECTORY_JOINTS) + index of the joint in
            the aligner's trajectory layout, −1 for a joint outside it.
        object_mask: (B, O) bool; grids: the SDF grids, None when the batch has no object.
        object_points: (B, O, P, 3) object-frame surface samples, None without objects.
        support_mask: (B, O, K_o) bool, support anchors (E_gnd).
        contact_window: (B, H, 2, N) bool, intended contact of each hand (left, right).
        hand_object_contact: (B,) bool, the clip's hand contacts are with an object.
        spacing_active: (B, H · 22, N) bool, spacing pair (h, j) at frame n (pair h · 22 + j).
    """

    num_frames: int
    camera_model: str
    human_mask: torch.Tensor
    locations: torch.Tensor
    keyframe_mask: torch.Tensor
    keyposes_2d: torch.Tensor
    keypose_mask: torch.Tensor
    keyposes_3d: torch.Tensor
    intrinsics: torch.Tensor
    world_to_camera: torch.Tensor
    s_2d: torch.Tensor
    s_3d: torch.Tensor
    trajectory_joints: torch.Tensor
    trajectory_mask: torch.Tensor
    intervals: torch.Tensor
    polylines_2d: torch.Tensor
    segments_2d: torch.Tensor
    paths_3d: torch.Tensor
    segments_3d: torch.Tensor
    lift_slot: torch.Tensor
    object_mask: torch.Tensor
    grids: SDFGrid | None
    object_points: torch.Tensor | None
    support_mask: torch.Tensor
    contact_window: torch.Tensor
    hand_object_contact: torch.Tensor
    spacing_active: torch.Tensor

    @property
    def batch_size(self) -> int:
        return self.human_mask.shape[0]

    def to(self, device: torch.device | str) -> "GuidanceTargets":
        """A copy with every tensor on ``device``."""
        def move(value):
            if isinstance(value, torch.Tensor):
                return value.to(device)
            if isinstance(value, SDFGrid):
                return SDFGrid(*(v.to(device) for v in value))
            return value
        return dataclasses.replace(self, **{f.name: move(getattr(self, f.name))
                                            for f in dataclasses.fields(self)})

    def with_lifted(self, keyposes_3d: torch.Tensor, trajectory_slots_3d: torch.Tensor,
                    slot_mask: torch.Tensor) -> "GuidanceTargets":
        """A copy whose 3D proxies are the alignment encoders' lifts (S2.4).

        Args:
            keyposes_3d: (B, K, H, 22, 3) K̂_3D, metres (``StoryboardAligner.encode_2d``'s
                ``kf_3d``), K and H as in these targets.
            trajectory_slots_3d: (B, S, P, 3) T̂_3D, metres, S >= H · len(TRAJECTORY_JOINTS)
                slots ordered (human, joint), P resampled points (its ``tr_3d``).
            slot_mask: (B, S) bool, slots with a trajectory (``tr_mask``).

        Returns:
            the targets with ``keyposes_3d`` and ``paths_3d`` / ``segments_3d`` replaced; a
            trajectory whose slot is missing or masked has no 3D path (E_tr^3D skips it).
        """
        if keyposes_3d.shape != self.keyposes_3d.shape:
            raise ValueError(f"keyposes_3d must be {tuple(self.keyposes_3d.shape)}, got "
                             f"{tuple(keyposes_3d.shape)}")
        b, h = self.human_mask.shape
        need = h * len(TRAJECTORY_JOINTS)
        shape = tuple(trajectory_slots_3d.shape)
        if len(shape) != 4 or shape[:2] != (b, slot_mask.shape[1]) or shape[1] < need:
            raise ValueError(f"trajectory_slots_3d must be (B={b}, S>={need}, P, 3) with slot_mask "
                             f"(B, S), got {tuple(trajectory_slots_3d.shape)} and "
                             f"{tuple(slot_mask.shape)}")
        slot = self.lift_slot.clamp_min(0)  # (B, H, Jt)
        batch = torch.arange(b, device=slot.device)[:, None, None]
        paths = trajectory_slots_3d[batch, slot]  # (B, S, P, 3) -> (B, H, Jt, P, 3)
        valid = (self.lift_slot >= 0) & slot_mask[batch, slot] & self.trajectory_mask
        segments = valid[..., None].expand(*valid.shape, paths.shape[-2] - 1)
        return dataclasses.replace(self, keyposes_3d=keyposes_3d, paths_3d=paths,
                                   segments_3d=segments.contiguous())


def without_perturbations(storyboard: Storyboard) -> Storyboard:
    """The storyboard as it would be drawn without hand-drawn perturbations (S4.1 step 5).

    Keyposes are the exact projections, each stroke is the clean smoothed polyline, and s_2D
    is recomputed from them (``storyboard.scales.s_2d``). For measuring energies on clean
    conditions; everything else is kept.
    """
    trajectories = tuple(dataclasses.replace(t, strokes=(np.asarray(t.clean),))
                         for t in storyboard.trajectories)
    s_2d = scales.s_2d(storyboard.keyposes_2d_clean, storyboard.keypose_visibility,
                       [t.clean for t in trajectories])
    return dataclasses.replace(storyboard, keyposes_2d=storyboard.keyposes_2d_clean,
                               trajectories=trajectories, s_2d=s_2d)


def contact_windows(events: Sequence[Event], num_humans: int, num_frames: int) -> np.ndarray:
    """(H, 2, N) bool: each hand's frames between its contact onsets and offsets.

    Onset and offset events of one hand (any partner) are counted: the hand is in contact
    while more onsets than offsets have happened (an event takes effect at its frame); an
    offset with no onset before it means the contact ran from frame 0.
    """
    delta = np.zeros((num_humans, 2, num_frames), np.int64)
    signs = {"contact_onset": 1, "contact_offset": -1}
    for event in events:
        if event.kind in signs and event.joint in WRISTS and 0 <= event.human < num_humans \
                and 0 <= event.frame < num_frames:
            delta[event.human, WRISTS.index(event.joint), event.frame] += signs[event.kind]
    running = np.cumsum(delta, -1)
    start = np.maximum(0, -running.min(-1, initial=0))  # contacts already on at frame 0
    return running + start[..., None] > 0


def _pad_stack(arrays: Sequence[np.ndarray], shape: tuple[int, ...], dtype) -> np.ndarray:
    """Stack arrays into one zero-padded (len, *shape) array, each in its leading corner."""
    out = np.zeros((len(arrays), *shape), dtype)
    for i, a in enumerate(arrays):
        out[(i, *tuple(slice(0, s) for s in a.shape))] = a
    return out


def _check_batch(storyboards: Sequence[Storyboard], objects: Mapping[str, ObjectRecord] | None,
                 object_names: Sequence[Sequence[str]], max_humans: int,
                 max_objects: int) -> None:
    """User errors of :func:`build_guidance_targets`, one line each."""
    if not storyboards or len(object_names) != len(storyboards):
        raise ValueError(f"need one object-name list per storyboard, got {len(object_names)} for "
                         f"{len(storyboards)} storyboards")
    for sb, names in zip(storyboards, object_names):
        where = f"storyboard of clip {sb.clip_id!r}"
        if sb.num_frames != storyboards[0].num_frames:
            raise InputFormatError(f"{where}: {sb.num_frames} frames, the batch has "
                                   f"{storyboards[0].num_frames}; batch clips of one length")
        if sb.keyposes_2d.shape[1] > max_humans or len(names) > max_objects:
            raise InputFormatError(f"{where}: {sb.keyposes_2d.shape[1]} humans / {len(names)} "
                                   f"objects, more than max_humans={max_humans} / "
                                   f"max_objects={max_objects}")
        if sb.camera.model != storyboards[0].camera.model:
            raise InputFormatError(f"{where}: camera model {sb.camera.model!r}, the batch has "
                                   f"{storyboards[0].camera.model!r}; batch one camera model")
        missing = [n for n in names if objects is None or n not in objects]
        if missing:
            raise InputFormatError(f"{where}: no object-table record for {missing[0]!r}; pass the "
                                   f"motion folder's meta/objects.parquet (load_motion_objects)")


def _keyframe_arrays(storyboards: Sequence[Storyboard], h: int) -> dict[str, np.ndarray]:
    k = max(sb.num_keyframes for sb in storyboards)
    visible = [np.asarray(sb.keypose_visibility, bool) for sb in storyboards]
    return dict(
        locations=_pad_stack([np.asarray(sb.keyframe_locations) for sb in storyboards], (k,),
                             np.float64),
        keyframe_mask=_pad_stack([np.ones(sb.num_keyframes, bool) for sb in storyboards], (k,),
                                 bool),
        keyposes_2d=_pad_stack([np.asarray(sb.keyposes_2d) for sb in storyboards],
                               (k, h, NUM_JOINTS, 2), np.float64),
        keypose_mask=_pad_stack(visible, (k, h, NUM_JOINTS), bool),
        keyposes_3d=_pad_stack([np.asarray(sb.keyposes_3d) for sb in storyboards],
                               (k, h, NUM_JOINTS, 3), np.float64),
        intrinsics=np.stack([sb.camera.intrinsics for sb in storyboards]).astype(np.float64),
        world_to_camera=np.stack([sb.camera.world_to_camera
                                  for sb in storyboards]).astype(np.float64),
        s_2d=np.array([sb.s_2d for sb in storyboards], np.float64),
        s_3d=np.array([sb.s_3d for sb in storyboards], np.float64),
        human_mask=_pad_stack([np.ones(sb.keyposes_2d.shape[1], bool) for sb in storyboards],
                              (h,), bool),
    )


def _drawn_polyline(strokes: Sequence[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Strokes -> one vertex list (V, 2) and its segment mask (V − 1,), breaks False."""
    vertices = np.concatenate([np.asarray(s, np.float64).reshape(-1, 2) for s in strokes])
    inside = [np.r_[np.ones(len(s) - 1, bool), False] for s in strokes if len(s)]
    return vertices, np.concatenate(inside)[:-1] if inside else np.zeros(0, bool)


def _trajectory_arrays(storyboards: Sequence[Storyboard], h: int) -> dict[str, np.ndarray]:
    per_human = [[[t for t in sb.trajectories if t.human == hh] for hh in range(h)]
                 for sb in storyboards]
    jt = max(1, max(len(ts) for clip in per_human for ts in clip))
    drawn = {(i, hh, s): _drawn_polyline(t.strokes) for i, clip in enumerate(per_human)
             for hh, ts in enumerate(clip) for s, t in enumerate(ts) if len(t.strokes)}
    v2 = max([2] + [len(v) for v, _ in drawn.values()])
    v3 = max([2] + [len(t.points_3d) for sb in storyboards for t in sb.trajectories])
    shape = (len(storyboards), h, jt)
    out = dict(trajectory_joints=np.zeros(shape, np.int64), trajectory_mask=np.zeros(shape, bool),
               intervals=np.zeros(shape + (2,)), polylines_2d=np.zeros(shape + (v2, 2)),
               segments_2d=np.zeros(shape + (v2 - 1,), bool), paths_3d=np.zeros(shape + (v3, 3)),
               segments_3d=np.zeros(shape + (v3 - 1,), bool),
               lift_slot=np.full(shape, -1, np.int64))
    for i, clip in enumerate(per_human):
        for hh, ts in enumerate(clip):
            for s, t in enumerate(ts):
                out["trajectory_joints"][i, hh, s], out["trajectory_mask"][i, hh, s] = t.joint, True
                out["intervals"][i, hh, s] = t.active_interval
                if t.joint in TRAJECTORY_JOINTS:  # the aligner's (human, joint) slot order
                    slot = hh * len(TRAJECTORY_JOINTS) + TRAJECTORY_JOINTS.index(t.joint)
                    out["lift_slot"][i, hh, s] = slot
                if (i, hh, s) in drawn:
                    vertices, mask = drawn[(i, hh, s)]
                    out["polylines_2d"][i, hh, s, :len(vertices)] = vertices
                    out["segments_2d"][i, hh, s, :len(mask)] = mask
                points = np.asarray(t.points_3d, np.float64)
                out["paths_3d"][i, hh, s, :len(points)] = points
                out["segments_3d"][i, hh, s, :max(len(points) - 1, 0)] = True
    return out


def _support_anchors(record: ObjectRecord, tolerance: float) -> np.ndarray:
    """(K_o,) bool: the box corners on the mesh's base (canonical y within ``tolerance`` of its
    lowest vertex). A corner below the base is not on the object (a lying barrel's oriented
    box is turned about its axis, so its corners poke below the floor it rests on)."""
    anchors = np.asarray(record.asset.anchors, np.float64)
    base = float(np.asarray(record.asset.vertices)[:, 1].min())
    support = np.zeros(len(anchors), bool)
    support[:_BOX_CORNERS] = np.abs(anchors[:_BOX_CORNERS, 1] - base) <= tolerance
    return support


def _object_arrays(object_names: Sequence[Sequence[str]],
                   objects: Mapping[str, ObjectRecord] | None, o: int, cfg: TargetConfig,
                   dtype: torch.dtype) -> dict:
    records = [[objects[n] for n in names] for names in object_names] if objects else \
        [[] for _ in object_names]
    real = [r for clip in records for r in clip]
    k_o = max([0] + [len(r.asset.anchors) for r in real])
    mask = _pad_stack([np.ones(len(clip), bool) for clip in records], (o,), bool)
    support = _pad_stack([np.stack([_support_anchors(r, cfg.support_tolerance) for r in clip])
                          if clip else np.zeros((0, k_o), bool) for clip in records],
                         (o, k_o), bool)
    if not real:
        return dict(object_mask=mask, grids=None, object_points=None, support_mask=support)
    samples = {}
    for r in real:
        if r.asset.name not in samples:
            rng = np.random.default_rng(clip_seed(cfg.seed, r.asset.name))
            samples[r.asset.name] = sample_object_surface(r.decimated_vertices, r.decimated_faces,
                                                          cfg.surface_samples, rng)
    points = _pad_stack([np.stack([samples[r.asset.name] for r in clip]) if clip else
                         np.zeros((0, cfg.surface_samples, 3)) for clip in records],
                        (o, cfg.surface_samples, 3), np.float64)
    padded = [clip + [None] * (o - len(clip)) for clip in records]
    return dict(object_mask=mask, grids=sdf_grids_from_records(padded, dtype=dtype),
                object_points=points, support_mask=support)


def _interaction_arrays(storyboards: Sequence[Storyboard], object_names: Sequence[Sequence[str]],
                        human_mask: np.ndarray) -> dict[str, np.ndarray]:
    """Contact windows and spacing activity (module docstring)."""
    b, h = human_mask.shape
    n = storyboards[0].num_frames
    windows = np.stack([contact_windows(sb.events, h, n) for sb in storyboards])  # (B, H, 2, N)
    with_object = np.array([len(names) > 0 for names in object_names])
    spacing = np.repeat(human_mask[:, :, None, None], NUM_JOINTS, 2).repeat(n, 3)  # (B, H, 22, N)
    spacing[:, :, list(WRISTS)] &= ~windows
    # Reading of S2.5.4 (module docstring): U_sp holds no pair of the two people while they
    # are in intended contact; the storyboard names the touching hand, not the touched part,
    # so every joint is released (was: the hands only, which left a hug's or a tap's arms and
    # trunks scored against the truth).
    person_contact = windows.any((1, 2)) & ~with_object[:, None]  # (B, N)
    spacing &= ~person_contact[:, None, None, :]
    return dict(contact_window=windows, hand_object_contact=with_object,
                spacing_active=spacing.reshape(b, h * NUM_JOINTS, n))


def build_guidance_targets(storyboards: Sequence[Storyboard],
                           objects: Mapping[str, ObjectRecord] | None,
                           object_names: Sequence[Sequence[str]], max_humans: int = 2,
                           max_objects: int = 1, cfg: TargetConfig = DEFAULT_TARGET_CONFIG,
                           dtype: torch.dtype = torch.float32,
                           device: torch.device | str | None = None) -> GuidanceTargets:
    """Batch the guidance targets of storyboards (module docstring); no motion needed.

    Args:
        storyboards: one per clip, all with the same number of frames and camera model.
        objects: the object table by name (``load_motion_objects``), or None without objects.
        object_names: per clip, its objects in slot order (``MotionClip.object_names``).
        max_humans, max_objects: slots H and O (the decoder's).
        cfg: object sampling.
        dtype, device: of the floating-point tensors.

    Raises:
        InputFormatError: clips of different lengths or camera models, too many humans or
            objects, or an object missing from the table.
    """
    _check_batch(storyboards, objects, object_names, max_humans, max_objects)
    arrays = {**_keyframe_arrays(storyboards, max_humans),
              **_trajectory_arrays(storyboards, max_humans)}
    arrays.update(_interaction_arrays(storyboards, object_names, arrays["human_mask"]))
    obj = _object_arrays(object_names, objects, max_objects, cfg, dtype)
    grids = obj.pop("grids")
    arrays.update(obj)

    def tensor(value):
        if value is None:
            return None
        value = torch.as_tensor(value, device=device)
        return value.to(dtype) if value.is_floating_point() else value

    if grids is not None:
        grids = SDFGrid(*(g.to(device) for g in grids))
    return GuidanceTargets(num_frames=storyboards[0].num_frames,
                           camera_model=storyboards[0].camera.model, grids=grids,
                           **{k: tensor(v) for k, v in arrays.items()})
