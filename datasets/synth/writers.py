"""Write generated scenes in the real CORE4D-Real and InterHuman on-disk layouts.

Formats (issue 2, "Real loaders — exact on-disk formats"); only these files are written,
plus the phase-label sidecar of ``phase_labels.py``:

CORE4D (``<root>/human_object_motions/<date>/<seq>/``), Y up, metres, 15 fps:
    ``person{1,2}_poses.npz``: one pickled dict in ``arr_0`` with ``betas`` (N, 10),
    ``expression`` (N, 10; left out in some sequences, as the real data sometimes does),
    ``global_orient`` (N, 3), ``transl`` (N, 3), ``body_pose`` (N, 21, 3) axis-angle,
    ``left_hand_pose`` / ``right_hand_pose`` (N, 12) zeros, ``joints`` (N, 127, 3); all float32,
    no ``vertices``. ``transl`` is the pelvis position (the generator's template has the
    pelvis at the origin). ``betas`` are constant per person and random: there is no SMPL-X
    model behind them, the skeleton is the rest pose scaled by the body's height factor.
    ``smooth_objposes.npy`` (N, 4, 4) float64; ``object_metadata.json``.
InterHuman (``<root>/``), Z up on disk, 30 fps:
    ``motions_processed/person{1,2}/<id>.npy`` (T, 492) float32, ``motions/<id>.pkl``
    (trans, root_orient, pose_body, betas per person), ``annots/<id>.txt``.

Joints beyond the 22 body joints (CORE4D's 22-126, InterHuman's 22-61) are landmarks
rigidly attached to a body joint with fixed rest-frame offsets — jaw, eyes, 15 finger joints
per hand, nose/ears, toes and heels, fingertips, 51 face points (in SMPL-X's order of groups,
positions only plausible, not fitted); InterHuman's hand rotations (joints 22-51) are
identity. Files are written atomically and byte-for-byte deterministically (the npz zip
entry has a fixed timestamp).
"""

from __future__ import annotations

import io
import json
import pickle
import zipfile
from pathlib import Path

import numpy as np

from sketch2colab.datasets.rotations import R2A, R2six
from sketch2colab.datasets.shard_folder import atomic_write_bytes
from sketch2colab.datasets.skeleton import HEAD, NUM_JOINTS
from sketch2colab.datasets.synth.animate import AnimatedScene
from sketch2colab.datasets.synth.phase_labels import (CORE4D_PHASE_FILE, INTERHUMAN_PHASE_DIR,
                                                      phase_labels_json)

CORE4D_JOINTS = 127
INTERHUMAN_JOINTS = 62
INTERHUMAN_ROTATIONS = 51
# Z-up (InterHuman on disk) from Y-up (project): p_z = p_y @ Z_UP_TO_Y_UP, R_z = C^T R_y.
Z_UP_TO_Y_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])


def _hand(side: float) -> tuple[list[tuple[int, tuple]], list[tuple[int, tuple]]]:
    """(15 finger joints, 5 fingertips) of one hand as (parent joint, rest offset)."""
    wrist = 20 if side > 0 else 21
    joints = [(wrist, (side * (0.09 + 0.03 * k), 0.0, 0.02 * (f - 2))) for f in range(5)
              for k in range(3)]
    tips = [(wrist, (side * 0.18, 0.0, 0.02 * (f - 2))) for f in range(5)]
    return joints, tips


def _landmarks(count: int) -> tuple[np.ndarray, np.ndarray]:
    """Parents (L,) and rest offsets (L, 3) of the extra landmarks 22..count-1."""
    left, left_tips = _hand(1.0)
    right, right_tips = _hand(-1.0)
    if count == INTERHUMAN_JOINTS:
        table = left + left_tips + right + right_tips
    else:
        face = [(HEAD, (0.0, -0.02, 0.06)), (HEAD, (0.03, 0.05, 0.08)), (HEAD, (-0.03, 0.05, 0.08))]
        head5 = [(HEAD, (0.0, 0.02, 0.11)), (HEAD, (-0.03, 0.05, 0.08)),
                 (HEAD, (0.03, 0.05, 0.08)), (HEAD, (-0.07, 0.03, 0.0)), (HEAD, (0.07, 0.03, 0.0))]
        feet = [(7, (0.01, -0.07, 0.19)), (7, (0.06, -0.07, 0.17)), (7, (0.0, -0.07, -0.05)),
                (8, (-0.01, -0.07, 0.19)), (8, (-0.06, -0.07, 0.17)), (8, (0.0, -0.07, -0.05))]
        grid = [(HEAD, (x, y, 0.09)) for y in (0.0, 0.03, 0.06) for x in np.linspace(-0.05, 0.05, 17)]
        table = face + left + right + head5 + feet + left_tips + right_tips + grid
    assert len(table) == count - NUM_JOINTS
    return np.array([p for p, _ in table]), np.array([o for _, o in table], np.float64)


def extended_joints(scene: AnimatedScene, person: int, count: int) -> np.ndarray:
    """(N, count, 3) body joints followed by the rigidly attached landmarks (module doc)."""
    body = scene.bodies[person]
    parents, offsets = _landmarks(count)
    offsets = offsets * scene.script.people[person].shape.scale
    extra = body.positions[:, parents] + np.einsum("nlij,lj->nli", body.global_rotations[:, parents],
                                                   offsets)
    return np.concatenate([body.positions, extra], axis=1)


def npz_dict_bytes(data: dict) -> bytes:
    """``np.savez(arr_0=np.array(data, dtype=object))`` bytes with a fixed zip timestamp."""
    array_buf = io.BytesIO()
    np.lib.format.write_array(array_buf, np.array(data, dtype=object), allow_pickle=True)
    out = io.BytesIO()
    with zipfile.ZipFile(out, "w", compression=zipfile.ZIP_STORED) as archive:
        archive.writestr(zipfile.ZipInfo("arr_0.npy", date_time=(1980, 1, 1, 0, 0, 0)),
                         array_buf.getvalue())
    return out.getvalue()


def npy_bytes(array: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, array)
    return buf.getvalue()


def _person_dict(scene: AnimatedScene, person: int, betas: np.ndarray, expression: bool) -> dict:
    body = scene.bodies[person]
    n = scene.num_frames
    axis_angle = R2A(body.local_rotations).astype(np.float32)  # (N, 22, 3)
    data = {"betas": np.repeat(betas[None].astype(np.float32), n, axis=0)}
    if expression:
        data["expression"] = np.zeros((n, 10), np.float32)
    data.update({
        "global_orient": axis_angle[:, 0],
        "transl": body.root_positions.astype(np.float32),
        "body_pose": axis_angle[:, 1:NUM_JOINTS],
        "left_hand_pose": np.zeros((n, 12), np.float32),
        "right_hand_pose": np.zeros((n, 12), np.float32),
        "joints": extended_joints(scene, person, CORE4D_JOINTS).astype(np.float32),
    })
    return data


def write_core4d_sequence(folder: Path, scene: AnimatedScene, obj_name: str, model_path: str,
                          rng: np.random.Generator) -> None:
    """Write one CORE4D sequence folder ``<root>/human_object_motions/<date>/<seq>/``.

    Args:
        folder: the sequence folder.
        scene: the animated scene (one object).
        obj_name: the name as written in ``object_metadata.json`` (case as given).
        model_path: ``obj_model_path`` value (relative to the CORE4D root).
        rng: draws the betas and whether ``expression`` is present.
    """
    expression = bool(rng.random() < 0.7)
    for person in range(2):
        betas = rng.normal(0.0, 0.5, size=10)
        atomic_write_bytes(folder / f"person{person + 1}_poses.npz",
                           npz_dict_bytes(_person_dict(scene, person, betas, expression)))
    atomic_write_bytes(folder / "smooth_objposes.npy",
                       npy_bytes(np.asarray(scene.script.object_transforms, np.float64)))
    write_json(folder / "object_metadata.json", {"obj_name": obj_name, "obj_model_path": model_path})
    write_json(folder / CORE4D_PHASE_FILE, phase_labels_json(scene.phases, scene.script.fps))


def interhuman_motion(scene: AnimatedScene, person: int) -> np.ndarray:
    """(T, 492) float32 processed InterHuman row block, Z up (module docstring)."""
    body = scene.bodies[person]
    n = scene.num_frames
    positions = extended_joints(scene, person, INTERHUMAN_JOINTS) @ Z_UP_TO_Y_UP  # (T, 62, 3)
    six = np.tile(np.array([1.0, 0.0, 0.0, 1.0, 0.0, 0.0]), (n, INTERHUMAN_ROTATIONS, 1))
    six[:, :NUM_JOINTS - 1] = R2six(body.local_rotations[:, 1:])  # joints 1..21
    return np.concatenate([positions.reshape(n, -1), six.reshape(n, -1)], axis=1).astype(np.float32)


def interhuman_raw(scene: AnimatedScene, betas: np.ndarray) -> dict:
    """The raw ``motions/<id>.pkl`` dict (Z up): trans, root_orient, pose_body, betas."""
    out = {}
    for person, body in enumerate(scene.bodies):
        root_z = Z_UP_TO_Y_UP.T @ body.local_rotations[:, 0]  # R_z = C^T R_y
        out[f"person{person + 1}"] = {
            "trans": (body.root_positions @ Z_UP_TO_Y_UP).astype(np.float32),
            "root_orient": R2A(root_z).astype(np.float32),
            "pose_body": R2A(body.local_rotations[:, 1:]).reshape(-1, 63).astype(np.float32),
            "betas": betas[person].astype(np.float32),
        }
    return out


def write_interhuman_sequence(root: Path, seq_id: str, scene: AnimatedScene,
                              rng: np.random.Generator) -> None:
    """Write one InterHuman sequence: both processed npy files, the raw pkl, annots, phases."""
    for person in range(2):
        atomic_write_bytes(root / "motions_processed" / f"person{person + 1}" / f"{seq_id}.npy",
                           npy_bytes(interhuman_motion(scene, person)))
    raw = interhuman_raw(scene, rng.normal(0.0, 0.5, size=(2, 10)))
    atomic_write_bytes(root / "motions" / f"{seq_id}.pkl", pickle.dumps(raw, protocol=4))
    atomic_write_bytes(root / "annots" / f"{seq_id}.txt",
                       ("\n".join(scene.script.texts) + "\n").encode())
    write_json(root / INTERHUMAN_PHASE_DIR / f"{seq_id}.json",
                phase_labels_json(scene.phases, scene.script.fps))


def write_json(path: Path, obj: object) -> None:
    """Deterministic JSON (sorted keys) written atomically."""
    atomic_write_bytes(path, (json.dumps(obj, indent=1, sort_keys=True) + "\n").encode())


def write_lines(path: Path, lines: list[str]) -> None:
    """A text file of one entry per line, written atomically."""
    atomic_write_bytes(path, "".join(f"{line}\n" for line in lines).encode())
