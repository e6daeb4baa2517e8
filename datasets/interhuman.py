"""InterHuman loader (Supp. S4.1, "Datasets"): two people, 30 fps, Z up on disk.

On-disk format (the only one this module reads)::

    <root>/motions_processed/person1/<id>.npy   (T, 492) float: 62 x 3 joint positions
    <root>/motions_processed/person2/<id>.npy   (0-21 are the body joints), then 51 x 6
                                                local 6D rotations; columns 186:312 are
                                                joints 1-21 in the layout
                                                R[:, :2].reshape(6) = [R00, R01, R10, R11, R20, R21]
    <root>/motions/<id>.pkl                     optional raw SMPL-X: data["person1"|"person2"]
                                                with trans (T, 3), root_orient (T, 3), ...
    <root>/annots/<id>.txt                      descriptions, one per line (three in the release)
    <root>/split/train.txt, val.txt, test.txt   split lists, each optional (missing splits
                                                are derived, ``splits.py`` rule (c));
                                                ignore_list.txt: ids to drop (the root itself
                                                works too, as InterGen reads them)

Conversion to the project's world frame (Y up, metres)::

    p_y = C p_z,   R_y = C R_z,   C = Z_UP_TO_Y_UP = [[1, 0, 0], [0, 0, 1], [0, -1, 0]]

applied to positions **and** global rotations; then the floor is put at y = 0 by
subtracting the lowest joint height of the sequence, taken over both people and all frames
(one shift for the pair, so their relative heights are kept).

Global rotations: the root's global rotation R_z = A2R(root_orient) when the raw pkl holds
``root_orient`` for that person; otherwise it is *estimated* by
:func:`estimate_root_rotation` from the hips and spine. The processed data are the
dataset's reference (InterGen never reads the pkl files): a pkl that cannot be used —
unreadable, not a dict, or a ``root_orient`` whose frame count or values disagree with the
processed motion — is ignored for the whole sequence, as if absent, and the fallback is
recorded (a ``RepairRecord`` of kind ``raw_pkl_ignored``). Joints 1-21's local rotations
are then chained to global with ``rotations.forward_kinematics``. The processed joint
positions (the dataset's own) are the positions.

Scan-time rejections (ignore list, a person's file or the descriptions missing, an id in
no split list while all three lists exist) are in :meth:`InterHumanSource.scan_skips`;
ids named in a list but with no motion file are not inputs and are not reported. Content
errors raise ``InputFormatError`` from :meth:`InterHumanSource.load_sequence`, for ingest
to record. Sequences of any length are loaded (InterGen drops motions shorter than 15
frames; ingest skips those shorter than one clip, see ``pipelines/ingest.py``).

Clips carry ``text`` = the descriptions joined by newlines and ``action`` = "" (InterHuman
has no action classes). ``<root>/motions/*.pkl`` is unpickled: only read datasets you trust.
"""

from __future__ import annotations

import pickle
from pathlib import Path

import numpy as np

from sketch2colab.datasets.errors import InputFormatError
from sketch2colab.datasets.motion import MotionClip, ObjectAsset
from sketch2colab.datasets.rotations import A2R, R2six, forward_kinematics, six2R
from sketch2colab.datasets.skeleton import HIPS, NUM_JOINTS, PELVIS, REST_OFFSETS
from sketch2colab.datasets.sources import RepairRecord, SequenceError, SkipRecord
from sketch2colab.datasets.splits import interhuman_splits, read_interhuman_ignore_list

FPS = 30.0
PROCESSED_DIR = "motions_processed"
PERSON_KEYS: tuple[str, str] = ("person1", "person2")
RAW_DIR = "motions"
ANNOTS_DIR = "annots"
NUM_COLUMNS = 492
POSITION_COLUMNS = slice(0, NUM_JOINTS * 3)       # joints 0-21, xyz
LOCAL_6D_COLUMNS = slice(62 * 3, 62 * 3 + 21 * 6)  # 186:312, joints 1-21
Z_UP_TO_Y_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
SPINE1 = 3
# The pelvis's direct children: rigidly attached to the pelvis frame, so their offsets
# from the pelvis rotate exactly with the root rotation.
ROOT_FIT_JOINTS: tuple[int, int, int] = (HIPS[0], HIPS[1], SPINE1)


def estimate_root_rotation(positions: np.ndarray) -> np.ndarray:
    """Root (pelvis) global rotation estimated from the hips and spine, by Kabsch's method.

    The left hip, right hip and spine1 are the pelvis's children, so
    ``p_j - p_pelvis = R_root o_j`` with o_j their rest offsets. R_root is the rotation
    that best maps the rest offsets ``REST_OFFSETS[(1, 2, 3)]`` onto the observed ones in
    the least-squares sense (Kabsch 1976). It is exact for bodies with the skeleton
    module's rest proportions (uniform scaling does not matter) and off by up to several
    degrees for other shapes: about 7 degrees at worst when the hip offsets are scaled by
    +-20 % and spine1 moves by 1 cm. The hips and spine1 sit 7-12 cm from the pelvis, so
    joint-position noise of a few mm also tilts the estimate by a few degrees.

    Notation: a_k -> rest offset, b_k -> observed offset, H = Σ_k a_k b_kᵀ = U S Vᵀ,
    R = V diag(1, 1, d) Uᵀ with d = sign det(V Uᵀ) (a proper rotation, never a reflection).

    Args:
        positions: (..., 22, 3) joint positions in any world frame.

    Returns:
        (..., 3, 3) rotation matrices in that frame.
    """
    rest = REST_OFFSETS[list(ROOT_FIT_JOINTS)]                                  # (3, 3) a_k rows
    observed = positions[..., list(ROOT_FIT_JOINTS), :] - positions[..., PELVIS:PELVIS + 1, :]
    cov = np.einsum("ki,...kj->...ij", rest, observed)                          # (..., 3, 3) H
    u, _, vt = np.linalg.svd(cov)
    v, ut = np.swapaxes(vt, -1, -2), np.swapaxes(u, -1, -2)
    d = np.where(np.linalg.det(v @ ut) < 0, -1.0, 1.0)                          # (...,)
    scale = np.stack([np.ones_like(d), np.ones_like(d), d], -1)                 # (..., 3)
    return (v * scale[..., None, :]) @ ut


def load_processed_motion(path: str | Path) -> np.ndarray:
    """One ``motions_processed/person*/<id>.npy`` -> (T, 492) float64, validated.

    Raises:
        InputFormatError: unreadable file, wrong shape or dtype, or NaN/inf.
    """
    path = Path(path)
    try:
        motion = np.load(path, allow_pickle=False)
    except Exception as err:  # np.load raises several types on a damaged file
        raise InputFormatError(f"{path}: cannot read the motion ({type(err).__name__}: "
                               f"{err}); re-download it") from err
    if motion.ndim != 2 or motion.shape[1] != NUM_COLUMNS or motion.shape[0] == 0:
        raise InputFormatError(f"{path}: motion must have shape (T, {NUM_COLUMNS}), got "
                               f"{motion.shape}")
    if not np.issubdtype(motion.dtype, np.floating):
        raise InputFormatError(f"{path}: motion must be floating point, got {motion.dtype}")
    if not np.all(np.isfinite(motion)):
        raise InputFormatError(f"{path}: motion contains NaN or inf")
    return motion.astype(np.float64)


def load_raw_root_orients(path: str | Path, num_frames: int) -> dict[str, np.ndarray]:
    """Root axis-angles (T, 3) per person key from a raw ``motions/<id>.pkl``.

    Persons whose entry or ``root_orient`` is absent are left out (their root rotation is
    then estimated).

    Raises:
        InputFormatError: the pickle cannot be read or is not a dict, or a ``root_orient``
            has the wrong shape, NaN/inf, or a frame count other than ``num_frames``.
    """
    path = Path(path)
    try:
        with open(path, "rb") as handle:
            data = pickle.load(handle)
    except Exception as err:  # unpickling raises many types on a damaged file
        raise InputFormatError(f"{path}: cannot read the raw motion ({type(err).__name__}: "
                               f"{err}); re-download it or delete it to estimate the root") from err
    if not isinstance(data, dict):
        raise InputFormatError(f"{path}: expected a dict with 'person1'/'person2', got "
                               f"{type(data).__name__}")
    orients: dict[str, np.ndarray] = {}
    for person in PERSON_KEYS:
        entry = data.get(person)
        if not isinstance(entry, dict) or entry.get("root_orient") is None:
            continue
        try:
            orient = np.asarray(entry["root_orient"], dtype=np.float64)
        except (TypeError, ValueError) as err:
            raise InputFormatError(f"{path}: {person}.root_orient is not numeric ({err})") from None
        if orient.shape != (num_frames, 3) or not np.all(np.isfinite(orient)):
            raise InputFormatError(f"{path}: {person}.root_orient must be finite with shape "
                                   f"({num_frames}, 3) to match the processed motion, got "
                                   f"{orient.shape}")
        orients[person] = orient
    return orients


def read_descriptions(path: str | Path) -> list[str]:
    """The non-blank lines of an ``annots/<id>.txt``.

    Raises:
        InputFormatError: unreadable or holds no description.
    """
    path = Path(path)
    try:
        lines = [line.strip() for line in path.read_text(encoding="utf-8").splitlines()]
    except (OSError, UnicodeDecodeError) as err:
        raise InputFormatError(f"{path}: cannot read the descriptions ({err})") from err
    lines = [line for line in lines if line]
    if not lines:
        raise InputFormatError(f"{path}: holds no description; restore it from the release")
    return lines


def person_motion_y_up(motion: np.ndarray, root_orient: np.ndarray | None = None,
                       ) -> tuple[np.ndarray, np.ndarray]:
    """A processed InterHuman motion -> Y-up positions and global rotations (not floored).

    Args:
        motion: (T, 492) processed row block (Z up).
        root_orient: (T, 3) raw root axis-angle in the Z-up frame, or None to estimate it.

    Returns:
        positions (T, 22, 3) and global rotation matrices (T, 22, 3, 3), Y up.
    """
    num_frames = len(motion)
    positions = motion[:, POSITION_COLUMNS].reshape(num_frames, NUM_JOINTS, 3) @ Z_UP_TO_Y_UP.T
    local = six2R(motion[:, LOCAL_6D_COLUMNS].reshape(num_frames, NUM_JOINTS - 1, 6))
    if root_orient is None:
        root = estimate_root_rotation(positions)                        # (T, 3, 3), Y up
    else:
        root = Z_UP_TO_Y_UP @ A2R(root_orient)                           # R_y = C R_z
    local_all = np.concatenate([root[:, None], local], axis=1)           # (T, 22, 3, 3)
    global_r, _ = forward_kinematics(local_all, positions[:, PELVIS], REST_OFFSETS)
    return positions, global_r


class InterHumanSource:
    """A scanned InterHuman root (implements ``sources.SequenceSource``).

    Args:
        root: the dataset root (holding ``motions_processed/``).
        split_seed: seed of the splits derived for missing split lists (``splits.py``).

    Raises:
        InputFormatError: missing root or person folders, no motions, bad split lists.
    """

    dataset = "interhuman"
    fps = FPS

    def __init__(self, root: str | Path, split_seed: int = 0) -> None:
        self.root = Path(root)
        person_dirs = [self.root / PROCESSED_DIR / person for person in PERSON_KEYS]
        for folder in person_dirs:
            if not folder.is_dir():
                raise InputFormatError(f"{folder}: folder not found; --root must be an "
                                       f"InterHuman root holding {PROCESSED_DIR}/person1|2/")
        ids = sorted({p.stem for folder in person_dirs for p in folder.glob("*.npy")})
        if not ids:
            raise InputFormatError(f"{person_dirs[0]}: no <id>.npy motions found")
        self._split_plan = interhuman_splits(self.root, ids, split_seed)
        ignored = read_interhuman_ignore_list(self.root)
        self._splits: dict[str, str] = {}
        self._skips: list[SkipRecord] = []
        for sid in ids:
            kind, reason = self._scan_reason(sid, self._split_plan.assigned, ignored)
            if reason:
                self._skips.append(SkipRecord(sid, str(self._motion_path(0, sid)), reason, kind))
            else:
                self._splits[sid] = self._split_plan.assigned[sid]

    def _motion_path(self, person: int, sid: str) -> Path:
        return self.root / PROCESSED_DIR / PERSON_KEYS[person] / f"{sid}.npy"

    def _scan_reason(self, sid: str, splits: dict[str, str], ignored: frozenset[str]
                     ) -> tuple[str, str]:
        """(skip kind, reason) of a sequence rejected at scan time, ("", "") if it is not."""
        if sid in ignored:
            return "ignored", "listed in ignore_list.txt"
        for person in range(len(PERSON_KEYS)):
            if not self._motion_path(person, sid).is_file():
                return "missing_file", f"{self._motion_path(person, sid)}: missing"
        if not (self.root / ANNOTS_DIR / f"{sid}.txt").is_file():
            return "missing_file", f"{self.root / ANNOTS_DIR / f'{sid}.txt'}: missing descriptions"
        if sid not in splits:
            return "unlisted", "in none of train.txt / val.txt / test.txt"
        return "", ""

    def sequence_ids(self) -> list[str]:
        """Ids that passed the scan, sorted."""
        return sorted(self._splits)

    def scan_skips(self) -> list[SkipRecord]:
        """Sequences rejected while scanning (ignore list, missing files, unlisted)."""
        return list(self._skips)

    def objects(self) -> dict[str, ObjectAsset]:
        """InterHuman is person-only: no objects."""
        return {}

    def describe(self) -> dict:
        """How the release was read (``meta/info.json``): where each split came from."""
        return {"splits": dict(self._split_plan.sources),
                "derived_splits": list(self._split_plan.derived)}

    def _root_orients(self, source_id: str, num_frames: int
                      ) -> tuple[dict[str, np.ndarray], list[RepairRecord]]:
        """Root axis-angles from the raw pkl, or none (and a repair record) if unusable."""
        raw = self.root / RAW_DIR / f"{source_id}.pkl"
        if not raw.is_file():
            return {}, []
        try:
            return load_raw_root_orients(raw, num_frames), []
        except InputFormatError as err:
            return {}, [RepairRecord(source_id, "raw_pkl_ignored",
                                     f"{err}; used the processed data only (root rotation "
                                     "estimated from the hips and spine)")]

    def load_sequence(self, source_id: str) -> MotionClip:
        """Load one full sequence at 30 fps, Y up, floor at y = 0 (module docstring)."""
        return self.load_sequence_with_repairs(source_id)[0]

    def load_sequence_with_repairs(self, source_id: str
                                   ) -> tuple[MotionClip, list[RepairRecord]]:
        """Load one full sequence and say whether the raw pkl had to be ignored.

        Raises:
            InputFormatError: unknown or rejected id, or a processed file breaks the format.
        """
        if source_id not in self._splits:
            raise InputFormatError(f"{self._motion_path(0, source_id)}: not a loadable "
                                   "sequence of this root (see scan_skips())")
        motions = [load_processed_motion(self._motion_path(p, source_id)) for p in range(2)]
        if len(motions[0]) != len(motions[1]):
            raise SequenceError(f"{self._motion_path(1, source_id)}: {len(motions[1])} frames "
                                f"but person1 has {len(motions[0])}; re-export the pair",
                                "frame_mismatch")
        orients, repairs = self._root_orients(source_id, len(motions[0]))
        people = [person_motion_y_up(m, orients.get(key)) for m, key in zip(motions, PERSON_KEYS)]
        positions = np.stack([p for p, _ in people])                       # (2, T, 22, 3)
        positions[..., 1] -= positions[..., 1].min()                       # floor at y = 0
        text = "\n".join(read_descriptions(self.root / ANNOTS_DIR / f"{source_id}.txt"))
        clip = MotionClip(
            clip_id=source_id, source_id=source_id, positions=positions,
            rotations_6d=R2six(np.stack([r for _, r in people])),      # (2, T, 22, 6)
            fps=FPS, split=self._splits[source_id], action="", text=text, dataset=self.dataset,
        )
        return clip, repairs
