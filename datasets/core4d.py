"""CORE4D-Real loader (Supp. S4.1, "Datasets"): two people and one rigid object, 15 fps.

On-disk format (Y up, metres; the only one this module reads)::

    <root>/action_labels.json                     {"<date>/<seq>": "<label>"}
    <root>/object_models/<category>/<obj_name>_m.obj      canonical frame, metres
    <root>/human_object_motions/<date>/<seq>/
        person1_poses.npz, person2_poses.npz      np.load(p, allow_pickle=True)["arr_0"].item()
        smooth_objposes.npy                       (N, 4, 4) world-from-object transforms
                                                  (older releases: object_poses_<obj>.npy)
        object_metadata.json                      {"obj_name", "obj_model_path"}

Each person dict holds ``betas`` (N, 10), ``global_orient`` (N, 3) and ``body_pose``
(N, 21, 3; (N, 63) is accepted too) axis-angle, ``transl`` (N, 3), ``left_hand_pose`` /
``right_hand_pose`` (N, 12), ``joints`` (N, 127, 3; 0-21 are the body joints), and
optionally ``expression`` and ``vertices`` (never read). Required keys are checked for
presence, shape, frame count and finiteness.

Rules (a sequence that breaks one is skipped with its reason and kind, never dropped
silently; see ``sources.SKIP_KINDS``):

* ``--root`` may also be the release folder or the motion folder, and the V2 folder name
  ``CORE4D_Real_human_object_motions_v2`` is read too (``core4d_release.py``);
* positions are the dataset's own ``joints[:, :22]``; global rotations come from the local
  axis-angle chain ``global_orient, body_pose`` through
  :func:`~sketch2colab.datasets.rotations.forward_kinematics` (6D convention of
  ``rotations.py``);
* the object's mesh is ``object_models/<obj_name[:-3]>/<obj_name>_m.obj`` matched
  case-insensitively (``Box021`` and ``box021`` both occur); ``obj_model_path`` is not
  used. Objects are named by their lower-cased ``obj_name``;
* object rotation blocks are used as they are when orthonormal to round-off
  (max |σ_i - 1| <= ``ROTATION_ROUNDOFF`` = 1e-5 over the singular values σ_i of R), and
  replaced by their nearest rotation U Vᵀ (polar decomposition, R = U diag(σ) Vᵀ) when
  they drift further, up to ``ROTATION_DRIFT_TOL`` = 0.2: CORE4D's time alignment
  (``benchmarks/data_processing/utils/time_align.py``) blends whole 4x4 matrices linearly
  and the released file is a smoothed version (``smooth_objposes``); a linear blend of
  two rotations θ apart has singular values (1, cos θ/2, cos θ/2), so 0.2 admits blends
  of rotations up to 73° apart. Repaired frames are counted (a
  ``RepairRecord``, in ``meta/info.json``). A block with det <= 0 (a reflection) or a
  singular value further from 1 (a scale) is not a rotation: the sequence is skipped.
  The bottom row of the 4x4 is not read (CORE4D's own tools ignore it too);
* the action class comes from the label by ``core4d_release.action_class`` (unknown
  first tokens -> "other", as CORE4D's evaluation code); ``text`` holds the raw label
  (CORE4D has no free-text captions); no sequence is skipped for its label;
* both people and the object have the same number of frames.

Scan-time rejections (missing files, bad metadata, unknown or unreadable mesh, not in an
official list) are in :meth:`Core4DSource.scan_skips` (official-list entries with no
folder on disk are not inputs and are not reported); content errors found while loading
(bad keys, shapes, NaN, frame counts, corrupt files, non-rotations) raise
``InputFormatError`` from :meth:`Core4DSource.load_sequence`, for ingest to record.
The loader does not move the floor: CORE4D is already Y up, and flooring is ingest's job.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh

from sketch2colab.datasets.anchors import matrix_to_pose7, mesh_anchors, transform_points
from sketch2colab.datasets.core4d_release import (ACTION_CLASSES, ACTION_LABELS_FILE,
                                                  MOTIONS_DIR, OTHER_ACTION, action_class,
                                                  describe_labels, resolve_core4d_root)
from sketch2colab.datasets.errors import ConfigError, InputFormatError
from sketch2colab.datasets.motion import MotionClip, ObjectAsset
from sketch2colab.datasets.rotations import A2R, R2six, forward_kinematics
from sketch2colab.datasets.skeleton import NUM_JOINTS, REST_OFFSETS
from sketch2colab.datasets.sources import RepairRecord, SequenceError, SkipRecord
from sketch2colab.datasets.splits import paper_split, read_core4d_official_splits

# Re-exported release facts (defined in core4d_release.py; other modules import them here).
__all__ = ["ACTION_CLASSES", "ACTION_LABELS_FILE", "MOTIONS_DIR", "Core4DSource", "action_class",
           "load_object_transforms", "load_person_motion", "nearest_rotations"]

FPS = 15.0
OBJECT_MODELS_DIR = "object_models"
PERSON_FILES: tuple[str, str] = ("person1_poses.npz", "person2_poses.npz")
OBJECT_POSES_FILE = "smooth_objposes.npy"
LEGACY_OBJECT_POSES_PREFIX = "object_poses_"  # + <obj_name> + ".npy"
OBJECT_METADATA_FILE = "object_metadata.json"
MESH_SUFFIX = "_m.obj"
ROTATION_ROUNDOFF = 1e-5   # max |σ - 1| used as is
ROTATION_DRIFT_TOL = 0.2   # max |σ - 1| repaired by polar decomposition (module docstring)
SPLIT_MODES: tuple[str, ...] = ("paper", "official")

# Required person keys -> trailing shape after the frame axis (None: any size >= 1;
# a tuple of alternatives lists accepted shapes). ``joints`` needs >= 22 joints.
_PERSON_KEYS: dict[str, tuple] = {
    "betas": (None,), "global_orient": (3,), "transl": (3,), "body_pose": ((21, 3), (63,)),
    "left_hand_pose": (None,), "right_hand_pose": (None,), "joints": (None, 3),
}


def _read_person_dict(path: Path) -> dict:
    try:
        with np.load(path, allow_pickle=True) as archive:
            if "arr_0" not in archive.files:
                raise InputFormatError(f"{path}: no 'arr_0' entry (found {archive.files}); "
                                       "expected np.savez(path, poses_dict)")
            data = archive["arr_0"].item()
    except InputFormatError:
        raise
    except Exception as err:  # np.load / unpickling raise many types on a damaged file
        raise InputFormatError(f"{path}: cannot read the pose file ({type(err).__name__}: "
                               f"{err}); re-download or re-export it") from err
    if not isinstance(data, dict):
        raise InputFormatError(f"{path}: 'arr_0' holds a {type(data).__name__}, expected the "
                               "dict of SMPL-X parameters")
    return data


def _person_field(data: dict, key: str, path: Path, num_frames: int | None) -> np.ndarray:
    if key not in data:
        raise InputFormatError(f"{path}: missing key {key!r} (has {sorted(data)}); re-export "
                               "the SMPL-X fit with all parameters")
    arr = np.asarray(data[key])
    if not np.issubdtype(arr.dtype, np.floating):
        raise InputFormatError(f"{path}: {key} must be floating point, got {arr.dtype}")
    spec = _PERSON_KEYS[key]
    options = spec if isinstance(spec[0], tuple) else (spec,)
    fits = any(arr.ndim == 1 + len(tail) and all(w is None or w == d for w, d in
               zip(tail, arr.shape[1:])) for tail in options)
    if not fits or arr.size == 0 or num_frames not in (None, arr.shape[0]):
        want = " or ".join("(N, " + ", ".join("*" if w is None else str(w) for w in t) + ")"
                           for t in options)
        frames = "" if num_frames is None else f" with N = {num_frames} (global_orient's frames)"
        raise InputFormatError(f"{path}: {key} must have shape {want}{frames}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise InputFormatError(f"{path}: {key} contains NaN or inf")
    return arr.astype(np.float64)


def load_person_motion(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """One CORE4D ``person*_poses.npz`` -> body joint positions and global 6D rotations.

    Args:
        path: the ``.npz`` file.

    Returns:
        positions (N, 22, 3) float64 metres (``joints[:, :22]``) and global rotations
        (N, 22, 6) float64 in the project's 6D convention.

    Raises:
        InputFormatError: unreadable file, missing key, wrong shape, frame-count mismatch
            between keys, or NaN/inf.
    """
    path = Path(path)
    data = _read_person_dict(path)
    num_frames = len(_person_field(data, "global_orient", path, None))
    fields = {key: _person_field(data, key, path, num_frames) for key in _PERSON_KEYS}
    if fields["joints"].shape[1] < NUM_JOINTS:
        raise InputFormatError(f"{path}: joints must hold at least {NUM_JOINTS} joints, got "
                               f"{fields['joints'].shape}")
    local_aa = np.concatenate([fields["global_orient"][:, None],
                               fields["body_pose"].reshape(num_frames, NUM_JOINTS - 1, 3)], 1)
    global_r, _ = forward_kinematics(A2R(local_aa), fields["transl"], REST_OFFSETS)
    return fields["joints"][:, :NUM_JOINTS], R2six(global_r)  # (N, 22, 3), (N, 22, 6)


def nearest_rotations(blocks: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Nearest rotations of 3x3 blocks (polar decomposition) and how far off they were.

    Notation: R = U diag(σ) Vᵀ (SVD) -> nearest orthonormal matrix U Vᵀ.

    Args:
        blocks: (..., 3, 3) matrices.

    Returns:
        rotations (..., 3, 3) = U Vᵀ, drift (...,) = max_i |σ_i - 1|, and det (...,) of
        the input blocks (<= 0: a reflection or degenerate, not a rotation).
    """
    u, sigma, vt = np.linalg.svd(blocks)
    return u @ vt, np.abs(sigma - 1.0).max(axis=-1), np.linalg.det(blocks)


def load_object_transforms(path: str | Path) -> tuple[np.ndarray, int, float]:
    """World-from-object transforms from ``smooth_objposes.npy``, drifted rotations repaired.

    Rotation blocks within ``ROTATION_ROUNDOFF`` of orthonormal are kept; those within
    ``ROTATION_DRIFT_TOL`` are replaced by their nearest rotation (module docstring).

    Returns:
        transforms (N, 4, 4) float64, the number of repaired frames, and the largest
        drift max |σ - 1| over all frames.

    Raises:
        InputFormatError: unreadable file, wrong shape or dtype, NaN/inf, or a rotation
            block that is not a rotation (det <= 0, or drift > ROTATION_DRIFT_TOL).
    """
    path = Path(path)
    try:
        transforms = np.load(path, allow_pickle=False)
    except Exception as err:  # np.load raises several types on a damaged file
        raise InputFormatError(f"{path}: cannot read the object poses ({type(err).__name__}: "
                               f"{err}); re-download it") from err
    if transforms.ndim != 3 or transforms.shape[1:] != (4, 4) or len(transforms) == 0:
        raise InputFormatError(f"{path}: object poses must have shape (N, 4, 4), got "
                               f"{transforms.shape}")
    if not np.issubdtype(transforms.dtype, np.floating) or not np.all(np.isfinite(transforms)):
        raise InputFormatError(f"{path}: object poses must be finite floats, got "
                               f"{transforms.dtype} with NaN/inf or non-float values")
    transforms = transforms.astype(np.float64)
    nearest, drift, det = nearest_rotations(transforms[:, :3, :3])
    bad = np.flatnonzero((det <= 0) | (drift > ROTATION_DRIFT_TOL))
    if len(bad):
        frame = int(bad[0])
        why = (f"det {det[frame]:.3g} <= 0 (a reflection)" if det[frame] <= 0 else
               f"singular values off 1 by {drift[frame]:.3g} > {ROTATION_DRIFT_TOL} (a scale)")
        raise InputFormatError(f"{path}: frame {frame} is not a rigid transform: rotation "
                               f"block {why}; {len(bad)} such frames, re-export the poses")
    repair = drift > ROTATION_ROUNDOFF
    transforms[repair, :3, :3] = nearest[repair]
    return transforms, int(repair.sum()), float(drift.max())


def load_object_asset(path: str | Path, name: str) -> ObjectAsset:
    """Read a canonical-frame mesh with trimesh and attach its anchors (``anchors.py``).

    Raises:
        InputFormatError: the file cannot be parsed or holds no triangles.
    """
    path = Path(path)
    try:
        mesh = trimesh.load(path, force="mesh", process=False)
    except Exception as err:  # trimesh raises parser-specific types
        raise InputFormatError(f"{path}: cannot read mesh ({type(err).__name__}: {err})") from err
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise InputFormatError(f"{path}: mesh has no triangles; re-export the object model")
    return ObjectAsset(name=name.lower(), category=name[:-3].lower(), vertices=mesh.vertices,
                       faces=mesh.faces, anchors=mesh_anchors(mesh.vertices, mesh.faces),
                       source_path=str(path))


def _read_json(path: Path) -> object:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise InputFormatError(f"{path}: not valid JSON ({err}); re-download it") from err


def _mesh_index(models_dir: Path) -> dict[tuple[str, str], list[Path]]:
    """(category, obj_name) lower-cased -> mesh files under ``object_models/``."""
    index: dict[tuple[str, str], list[Path]] = {}
    if models_dir.is_dir():
        for path in sorted(models_dir.glob("*/*")):
            if path.is_file() and path.name.lower().endswith(MESH_SUFFIX):
                key = (path.parent.name.lower(), path.name[:-len(MESH_SUFFIX)].lower())
                index.setdefault(key, []).append(path)
    return index


@dataclass(frozen=True)
class _SequenceFiles:
    """What the scan found for one loadable-looking sequence."""

    folder: Path
    object_poses: Path
    object_name: str  # lower-cased
    label: str | None  # None: no entry in action_labels.json


class Core4DSource:
    """A scanned CORE4D-Real root (implements ``sources.SequenceSource``).

    Args:
        root: the ``CORE4D_Real`` folder, the release folder holding it, or its motion
            folder (``core4d_release.resolve_core4d_root``).
        split_mode: ``"paper"`` (80/5/15 from ``split_seed``, over every sequence folder
            found, so fixing one broken sequence does not reshuffle the others) or
            ``"official"`` (CORE4D's lists; see ``splits.py``).
        split_seed: seed of the paper split.
        official_lists_dir: folder of the official lists (default: the resolved root).

    Raises:
        ConfigError: unknown split mode.
        InputFormatError: missing/empty root, no ``action_labels.json``, bad split lists.
    """

    dataset = "core4d"
    fps = FPS

    def __init__(self, root: str | Path, split_mode: str = "paper", split_seed: int = 0,
                 official_lists_dir: str | Path | None = None) -> None:
        if split_mode not in SPLIT_MODES:
            raise ConfigError(f"split_mode must be one of {SPLIT_MODES}, got {split_mode!r}")
        self._layout = resolve_core4d_root(root)
        self.root = self._layout.root
        self._skips: list[SkipRecord] = []
        folders = self._sequence_folders(self._layout.motions)
        if not folders:
            raise InputFormatError(f"{self._layout.motions}: no <date>/<seq> sequence folders "
                                   "found")
        if split_mode == "paper":
            self._splits = paper_split(folders, split_seed)
        else:
            self._splits = read_core4d_official_splits(official_lists_dir or self.root)
        self._labels = self._read_labels()
        self._meshes = _mesh_index(self.root / OBJECT_MODELS_DIR)
        self._assets: dict[str, ObjectAsset] = {}
        self._asset_errors: dict[str, SequenceError] = {}
        self._files: dict[str, _SequenceFiles] = {}
        for sid, folder in folders.items():
            try:
                self._files[sid] = self._scan_sequence(sid, folder)
            except SequenceError as err:
                self._skips.append(SkipRecord(sid, str(folder), str(err), err.kind))

    def _sequence_folders(self, motions: Path) -> dict[str, Path]:
        folders: dict[str, Path] = {}
        for date in sorted(p for p in motions.iterdir() if p.is_dir()):
            seqs = sorted(p for p in date.iterdir() if p.is_dir())
            if not seqs:
                self._skips.append(SkipRecord(date.name, str(date),
                                              "date folder holds no sequence folders",
                                              "empty_folder"))
            folders.update({f"{date.name}/{seq.name}": seq for seq in seqs})
        return folders

    def _read_labels(self) -> dict[str, str]:
        path = self.root / ACTION_LABELS_FILE
        if not path.is_file():
            raise InputFormatError(f"{path}: action labels not found; copy the release's "
                                   f"{ACTION_LABELS_FILE} into the root")
        labels = _read_json(path)
        if not isinstance(labels, dict) or not all(isinstance(v, str) for v in labels.values()):
            raise InputFormatError(f"{path}: expected a JSON object "
                                   '{"<date>/<seq>": "<label>"} of strings')
        return labels

    def _scan_sequence(self, sid: str, folder: Path) -> _SequenceFiles:
        """Check one folder's files and metadata; raises SequenceError with the reason."""
        for name in PERSON_FILES + (OBJECT_METADATA_FILE,):
            if not (folder / name).is_file():
                raise SequenceError(f"{folder / name}: missing", "missing_file")
        try:
            meta = _read_json(folder / OBJECT_METADATA_FILE)
        except InputFormatError as err:
            raise SequenceError(str(err), "bad_metadata") from None
        obj_name = meta.get("obj_name") if isinstance(meta, dict) else None
        if not isinstance(obj_name, str) or len(obj_name) < 4:
            raise SequenceError(f"{folder / OBJECT_METADATA_FILE}: needs a string 'obj_name' "
                                f"like 'box021', got {obj_name!r}", "bad_metadata")
        poses = self._object_poses_path(folder, obj_name)
        if sid not in self._splits:
            raise SequenceError(f"{sid!r} is in none of the official split lists (the "
                                "official release has no val split)", "unlisted")
        self._asset(obj_name)
        return _SequenceFiles(folder, poses, obj_name.lower(), self._labels.get(sid))

    def _object_poses_path(self, folder: Path, obj_name: str) -> Path:
        if (folder / OBJECT_POSES_FILE).is_file():
            return folder / OBJECT_POSES_FILE
        legacy = (LEGACY_OBJECT_POSES_PREFIX + obj_name + ".npy").lower()
        matches = [p for p in sorted(folder.iterdir()) if p.name.lower() == legacy]
        if len(matches) != 1:
            raise SequenceError(f"{folder / OBJECT_POSES_FILE}: missing (nor one "
                                f"{LEGACY_OBJECT_POSES_PREFIX}{obj_name}.npy, any case)",
                                "missing_file")
        return matches[0]

    def _asset(self, obj_name: str) -> ObjectAsset:
        """The object's asset, read once; a failure is remembered and re-raised."""
        name = obj_name.lower()
        if name in self._asset_errors:
            raise self._asset_errors[name]
        if name not in self._assets:
            key = (name[:-3], name)
            paths = self._meshes.get(key, [])
            try:
                if len(paths) != 1:
                    found = "unknown mesh" if not paths else f"ambiguous mesh ({len(paths)} files)"
                    raise InputFormatError(
                        f"{self.root / OBJECT_MODELS_DIR / key[0] / (obj_name + MESH_SUFFIX)}: "
                        f"{found} for object {obj_name!r} (matched case-insensitively)")
                self._assets[name] = load_object_asset(paths[0], name)
            except InputFormatError as err:
                self._asset_errors[name] = SequenceError(str(err), "mesh")
                raise self._asset_errors[name] from None
        return self._assets[name]

    def sequence_ids(self) -> list[str]:
        """Ids ``<date>/<seq>`` that passed the scan, sorted."""
        return sorted(self._files)

    def scan_skips(self) -> list[SkipRecord]:
        """Sequences (and empty date folders) rejected while scanning, with reasons."""
        return list(self._skips)

    def objects(self) -> dict[str, ObjectAsset]:
        """Meshes used by the loadable sequences, by lower-case name."""
        return dict(sorted(self._assets.items()))

    def describe(self) -> dict:
        """How the release was read (``meta/info.json``): folders and the action mapping."""
        return {"motions_dir": self._layout.motions.name, "notes": list(self._layout.notes),
                "actions": describe_labels({sid: f.label for sid, f in self._files.items()})}

    def load_sequence(self, source_id: str) -> MotionClip:
        """Load one full sequence at 15 fps (see the module docstring for the rules)."""
        return self.load_sequence_with_repairs(source_id)[0]

    def load_sequence_with_repairs(self, source_id: str
                                   ) -> tuple[MotionClip, list[RepairRecord]]:
        """Load one full sequence and say what was repaired (drifted object rotations).

        Raises:
            InputFormatError: the id was not found or was rejected by the scan, or a file's
                content breaks the format (the message names the file).
        """
        files = self._files.get(source_id)
        if files is None:
            raise InputFormatError(f"{self._layout.motions / source_id}: not a loadable "
                                   "sequence of this root (see scan_skips())")
        people = [load_person_motion(files.folder / name) for name in PERSON_FILES]
        transforms, repaired, drift = load_object_transforms(files.object_poses)
        counts = [len(people[0][0]), len(people[1][0]), len(transforms)]
        if len(set(counts)) != 1:
            raise SequenceError(f"{files.folder}: frame counts differ (person1 {counts[0]}, "
                                f"person2 {counts[1]}, object {counts[2]}); re-export the "
                                "sequence", "frame_mismatch")
        asset = self._assets[files.object_name]
        poses = matrix_to_pose7(transforms)[None]  # (1, N, 7)
        clip = MotionClip(
            clip_id=source_id, source_id=source_id,
            positions=np.stack([p for p, _ in people]),        # (2, N, 22, 3)
            rotations_6d=np.stack([r for _, r in people]),     # (2, N, 22, 6)
            fps=FPS, object_poses=poses.astype(np.float32),
            object_anchors=transform_points(poses, asset.anchors[None]),  # (1, N, 10, 3)
            object_names=(asset.name,), split=self._splits[source_id],
            action=OTHER_ACTION if files.label is None else action_class(files.label),
            text=files.label or "", dataset=self.dataset,
        )
        repairs = [RepairRecord(source_id, "object_rotation_reorthonormalised",
                                f"{files.object_poses}: {repaired} of {len(transforms)} "
                                f"rotation blocks off orthonormal by up to {drift:.3g} "
                                "(max |σ - 1|), replaced by the nearest rotation", repaired)]
        return clip, repairs if repaired else []
