"""``s2c evaluate``: generated motion against its reference and storyboards, the paper's columns (Supp. S4.5).

Joins a generated folder (``s2c sample``) to the reference motion folder and the storyboard
folder by ``reference_clip_id`` (several samples per storyboard are allowed), then computes:

- per clip (:mod:`.clip_metrics`): Key-2D, Key-3D, Traj-2D, Traj-3D, Foot-skate, ObjPos-3D and
  Anchor-Err (clips with objects), and Penetration (S56, capsule bodies, the ground and the
  objects' SDF grids, ``models.metrics.penetration_from_motion``);
- Fig. 4's contact diagnostics (:func:`contact_diagnostics`): Contact F1 of the contacts the
  generated motion makes against the reference's, and — when the generator recorded a CTMC
  occupancy — ECE and Brier of its contact probability π(contact) + π(hold) against them. A
  contact is the engagement level >= "contact" of the phase pseudo-labels
  (``models/phases.py``: hand–target distance and relative speed), thresholded at 0.5;
- over the split: FMD, the Fréchet distance between Gaussians of per-clip kinematic features
  (:func:`kinematic_features`; evaluator-free); and, with an evaluator run, FID, R-Precision
  top-1/2/3, MM Dist, Diversity and MModality (``models/metrics/distribution.py``) on its
  embeddings.

Protocols (``models/metrics/protocols.py``): Average (the storyboard's constraints) or Cross — the
generated folder must have been sampled under the protocol evaluated (``s2c sample --protocol``,
recorded in its ``info.json`` with the subsets' seed); under Cross the trajectory columns
cover all 22 joints at each human's constrained frames, and each clip's subset is recorded.

Rows: the generated folder, and always the ground truth (the reference against itself) so a
reader sees the floor of each column. Writes ``metrics.json`` (per clip and aggregate),
``metrics.csv`` (aggregate, one row per method) and ``report.md``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Protocol, Sequence

import numpy as np
import torch

from sketch2colab.datasets.errors import InputFormatError
from sketch2colab.datasets.generated_shards import KIND as GENERATED_KIND, load_generation_records
from sketch2colab.datasets.motion import MotionClip
from sketch2colab.datasets.motion_shards import load_motion_folder, load_motion_objects
from sketch2colab.datasets.shard_folder import INFO_PATH, OBJECTS_PATH, atomic_write_json, read_info
from sketch2colab.datasets.skeleton import PELVIS
from sketch2colab.models import metrics as M
from sketch2colab.models.energies import sample_object_surface, sdf_grids_from_records
from sketch2colab.models.phases import clip_pseudo_labels, contact_probability, frames_from_latent
from sketch2colab.pipelines.training.ctmc_data import clip_boxes, object_boxes
from sketch2colab.pipelines.evaluation.clip_metrics import clip_metrics, mean_metrics
from sketch2colab.pipelines.evaluation.report import write_report
from sketch2colab.storyboard.shards import load_storyboard_folder
from sketch2colab.storyboard.types import Storyboard

SURFACE_SAMPLES = 256


class Embedder(Protocol):
    """A trained text–motion evaluator (``s2c train evaluator``)."""

    def encode_motion(self, clips: Sequence[MotionClip]) -> np.ndarray: ...

    def encode_text(self, texts: Sequence[str]) -> np.ndarray: ...


@dataclass(frozen=True)
class EvaluationInputs:
    """Generated clips (with their reference ids and CTMC occupancies), references and storyboards by id."""

    generated: list[MotionClip]
    reference_ids: list[str]
    occupancies: list[np.ndarray]
    references: dict[str, MotionClip]
    storyboards: dict[str, Storyboard]
    objects: dict
    boxes: dict


def load_inputs(generated_dir: Path, reference_dir: Path, storyboard_dir: Path, split: str) -> EvaluationInputs:
    """Read and join the three folders; one-line errors for clips that do not match."""
    generated = list(load_motion_folder(generated_dir, split))
    if not generated:
        raise InputFormatError(f"{generated_dir}: no generated clips in the {split} split")
    records = {r.clip_id: r for r in load_generation_records(generated_dir, split)}
    refs = {c.clip_id: c for c in load_motion_folder(reference_dir, split)}
    boards = {sb.clip_id: sb for sb in load_storyboard_folder(storyboard_dir, split)}
    ids = [records[c.clip_id].reference_clip_id for c in generated]
    for clip, ref_id in zip(generated, ids):
        if ref_id not in refs or ref_id not in boards:
            where = reference_dir if ref_id not in refs else storyboard_dir
            raise InputFormatError(f"{generated_dir}: clip {clip.clip_id!r} was generated from {ref_id!r}, which "
                                   f"{where} lacks; evaluate against the folders it was sampled from")
        ref = refs[ref_id]
        if (clip.num_frames, clip.fps, clip.num_humans) != (ref.num_frames, ref.fps, ref.num_humans):
            raise InputFormatError(f"{generated_dir}: clip {clip.clip_id!r} has {clip.num_frames} frames at "
                                   f"{clip.fps:g} fps, its reference {ref.num_frames} at {ref.fps:g} fps")
    objects = load_motion_objects(reference_dir) if (Path(reference_dir) / OBJECTS_PATH).is_file() else {}
    occupancies = [records[c.clip_id].phase_occupancy for c in generated]
    return EvaluationInputs(generated, ids, occupancies, refs, boards, objects, object_boxes(reference_dir))


def contact_frames(clip: MotionClip, boxes: dict) -> np.ndarray:
    """(N,) bool frames in contact (engagement level >= contact, pseudo-labels, S = 3)."""
    labels = torch.tensor(clip_pseudo_labels(clip, clip_boxes(clip, boxes), 3))
    return (contact_probability(labels) > 0.5).numpy()


def contact_probability_frames(occupancy: np.ndarray, num_frames: int) -> torch.Tensor:
    """A CTMC occupancy (T_lat, S >= 2) -> (N,) float64 contact probability π(contact) + π(hold) per frame."""
    prob = contact_probability(torch.tensor(np.asarray(occupancy), dtype=torch.float64))  # (T_lat,)
    # the occupancy is stored as float32: π(contact) + π(hold) can exceed 1 by rounding (1 + 4.5e-8 seen)
    return frames_from_latent(prob[:, None], num_frames)[:, 0].clamp(0.0, 1.0)


def contact_diagnostics(clip: MotionClip, reference: MotionClip, occupancy: np.ndarray, boxes: dict) -> dict:
    """Contact F1 (per clip) and, with a CTMC occupancy (T_lat, S >= 2), ECE and Brier (module docstring)."""
    truth = torch.tensor(contact_frames(reference, boxes))[None]
    made = torch.tensor(contact_frames(clip, boxes))[None]
    out = {"contact_f1": float(M.contact_f1(made, truth)[0])}
    if occupancy.ndim == 2 and occupancy.shape[-1] >= 2:
        prob = contact_probability_frames(occupancy, clip.num_frames)
        out["ece"] = 100.0 * M.expected_calibration_error(prob[None], truth)
        out["brier"] = M.brier_score(prob[None], truth)
    return out


def penetration_of(clip: MotionClip, objects: dict) -> float:
    """Penetration (S56) of one clip: ground plane, both capsule bodies, its objects' SDF grids."""
    pos = torch.tensor(np.asarray(clip.positions), dtype=torch.float64)[None]
    if clip.num_objects == 0 or not objects:
        return float(M.penetration_from_motion(pos)[0])
    recs = [objects[name] for name in clip.object_names]
    rng = np.random.default_rng(0)
    points = np.stack([sample_object_surface(r.decimated_vertices, r.decimated_faces, SURFACE_SAMPLES, rng)
                       for r in recs])
    grids = sdf_grids_from_records([recs], dtype=torch.float64)
    return float(M.penetration_from_motion(pos, torch.tensor(np.asarray(clip.object_poses), dtype=torch.float64)[None],
                                           torch.tensor(points, dtype=torch.float64)[None], grids)[0])


def kinematic_features(clip: MotionClip) -> np.ndarray:
    """Evaluator-free clip features for FMD: per human, mean and std over frames of the
    pelvis-relative joints (66 + 66), of joint speeds (22 + 22, m/s) and the pelvis height (2)."""
    pos = np.asarray(clip.positions, np.float64)  # (H, N, 22, 3)
    rel = (pos - pos[:, :, PELVIS:PELVIS + 1]).reshape(*pos.shape[:2], -1)
    speed = np.linalg.norm(np.diff(pos, axis=1), axis=-1) * clip.fps  # (H, N-1, 22)
    height = pos[:, :, PELVIS, 1:2]
    parts = [rel.mean(1), rel.std(1), speed.mean(1), speed.std(1), height.mean(1), height.std(1)]
    return np.concatenate(parts, axis=1).reshape(-1)


def _distribution_metrics(generated: Sequence[MotionClip], reference_ids: Sequence[str], refs: dict,
                          embedder: Embedder | None, seed: int) -> dict[str, float]:
    real = [refs[i] for i in dict.fromkeys(reference_ids)]
    out = {"fmd": float("nan")}
    if len(generated) >= 2 and len(real) >= 2:
        out["fmd"] = M.fid(np.stack([kinematic_features(c) for c in generated]),
                           np.stack([kinematic_features(c) for c in real]))
    if embedder is None:
        return out
    rng = np.random.default_rng(seed)
    gen_emb, real_emb = embedder.encode_motion(generated), embedder.encode_motion(real)
    text_emb = embedder.encode_text([refs[i].text or refs[i].action for i in reference_ids])
    out["fid"] = M.fid(gen_emb, real_emb) if len(generated) >= 2 else float("nan")
    out.update(_alignment(text_emb, gen_emb, rng))
    pairs = min(M.distribution.DIVERSITY_PAIRS, len(gen_emb))
    out["diversity"] = M.diversity(gen_emb, rng, pairs) if pairs >= 2 else float("nan")
    out["diversity_pairs"] = float(pairs)
    out.update(_mmodality(gen_emb, reference_ids, rng))
    return out


def _alignment(text_emb: np.ndarray, gen_emb: np.ndarray, rng: np.random.Generator) -> dict[str, float]:
    """R-Precision top-1/2/3 and MM Dist in groups of 32, or of all pairs when there are fewer.

    Smaller groups than the protocol's 32 (a deviation, recorded as ``r_precision_group`` and
    noted in the report) make R-Precision easier: compare rows of one report only.
    """
    group = min(M.distribution.R_PRECISION_GROUP, len(gen_emb))
    out = {f"r_precision_top{k}": float("nan") for k in (1, 2, 3)}
    out.update(mm_dist=float("nan"), r_precision_group=float(group))
    if group >= 2:
        align = M.text_motion_alignment(text_emb, gen_emb, rng, group, min(3, group))
        out.update({f"r_precision_top{k + 1}": float(v) for k, v in enumerate(align.r_precision)})
        out["mm_dist"] = align.mm_dist
    return out


def _mmodality(embeddings: np.ndarray, reference_ids: Sequence[str], rng: np.random.Generator) -> dict[str, float]:
    """MModality over storyboards with >= 2 samples each, with 10 pairs per storyboard or, with fewer
    samples, as many as there are samples (recorded as ``mmodality_pairs``; NaN when a storyboard has one)."""
    by_ref: dict[str, list[int]] = {}
    for i, ref in enumerate(reference_ids):
        by_ref.setdefault(ref, []).append(i)
    samples = min(len(v) for v in by_ref.values()) if by_ref else 0
    pairs = min(M.distribution.MULTIMODALITY_PAIRS, samples)
    if pairs < 2:
        return {"mmodality": float("nan"), "mmodality_pairs": float(pairs)}
    groups = np.stack([embeddings[idx[:samples]] for idx in by_ref.values()])  # (T, R, d)
    return {"mmodality": M.multimodality(groups, rng, pairs), "mmodality_pairs": float(pairs)}


def protocol_notes(aggregate: dict[str, dict[str, float]]) -> list[str]:
    """Report lines for distribution metrics computed on fewer samples than the protocol's
    (one line per distinct shortfall, naming the rows it applies to)."""
    by_text: dict[str, list[str]] = {}
    for name, row in aggregate.items():
        small = [f"{what} {int(row[key])} (protocol {full})" for key, what, full in
                 (("r_precision_group", "R-Precision / MM Dist groups of", M.distribution.R_PRECISION_GROUP),
                  ("diversity_pairs", "Diversity pairs", M.distribution.DIVERSITY_PAIRS),
                  ("mmodality_pairs", "MModality pairs", M.distribution.MULTIMODALITY_PAIRS))
                 if key in row and np.isfinite(row[key]) and row[key] < full]
        if small:
            by_text.setdefault("; ".join(small), []).append(name)
    return [f"{', '.join(names)}: {text} — too few clips for the protocol's sizes; compare rows of this report "
            f"only." for text, names in by_text.items()]


def load_evaluator(run_dir: str | Path, reference_dir: str | Path) -> Embedder:
    """The frozen evaluator of ``run_dir`` (``s2c train evaluator``) for ``reference_dir``.

    Raises:
        InputFormatError: not an evaluator run, or one trained on another motion folder.
    """
    from sketch2colab.models.evaluator_api import FrozenEvaluator

    evaluator = FrozenEvaluator.load(run_dir)
    evaluator.check_reference(reference_dir)
    return evaluator


def sampled_protocol(generated_dir: Path) -> tuple[str, int]:
    """(protocol, Cross subsets' seed) a generated folder was sampled under; "average" for folders
    without the record (sampled before it existed, or written by hand)."""
    if not (generated_dir / INFO_PATH).is_file():
        return "average", 0
    sample = read_info(generated_dir, GENERATED_KIND).config.get("sample", {})
    return str(sample.get("protocol", "average")), int(sample.get("protocol_seed", 0))


def _protocol_fields(sb: Storyboard, ref: MotionClip, protocol: str, protocol_seed: int) -> tuple[dict, dict]:
    """(clip_metrics keyword arguments, per-clip record) of one storyboard under the protocol."""
    if protocol == "average":
        return {}, {}
    chi = torch.from_numpy(M.trajectory_constraint_mask(sb, ref.num_humans))[None]
    masks = M.cross_protocol(chi, [sb.clip_id], protocol_seed)
    joints = " ".join(str(j) for j in M.cross_subset(sb.clip_id, protocol_seed))
    return {"evaluate_mask": masks.evaluate[0].numpy()}, {"cross_joints": joints}


def evaluate_rows(inputs: EvaluationInputs, embedder: Embedder | None, seed: int, protocol: str = "average",
                  protocol_seed: int = 0) -> tuple[dict, dict]:
    """Per-clip and aggregate metrics of the generated clips and of the ground-truth row."""
    per_clip: dict[str, list[dict]] = {"generated": [], "ground_truth": []}
    for clip, ref_id, occ in zip(inputs.generated, inputs.reference_ids, inputs.occupancies):
        ref, sb = inputs.references[ref_id], inputs.storyboards[ref_id]
        kwargs, record = _protocol_fields(sb, ref, protocol, protocol_seed)
        row = {**clip_metrics(clip, ref, sb, **kwargs), "penetration": penetration_of(clip, inputs.objects),
               **contact_diagnostics(clip, ref, occ, inputs.boxes)}
        per_clip["generated"].append({"clip_id": clip.clip_id, "reference_clip_id": ref_id, **record, **row})
    for ref_id in dict.fromkeys(inputs.reference_ids):
        ref, sb = inputs.references[ref_id], inputs.storyboards[ref_id]
        kwargs, record = _protocol_fields(sb, ref, protocol, protocol_seed)
        row = {**clip_metrics(ref, ref, sb, **kwargs), "penetration": penetration_of(ref, inputs.objects),
               **contact_diagnostics(ref, ref, np.zeros((0, 0)), inputs.boxes)}
        per_clip["ground_truth"].append({"clip_id": ref_id, "reference_clip_id": ref_id, **record, **row})
    gt_clips = [inputs.references[i] for i in dict.fromkeys(inputs.reference_ids)]
    aggregate = {
        "generated": {**_means(per_clip["generated"]),
                      **_distribution_metrics(inputs.generated, inputs.reference_ids, inputs.references,
                                              embedder, seed)},
        "ground_truth": {**_means(per_clip["ground_truth"]),
                         **_distribution_metrics(gt_clips, list(dict.fromkeys(inputs.reference_ids)),
                                                 inputs.references, embedder, seed)},
    }
    return per_clip, aggregate


def _means(rows: list[dict]) -> dict[str, float]:
    values = [{k: v for k, v in r.items() if isinstance(v, float)} for r in rows]
    return {**mean_metrics(values), "clips": float(len(rows))}


def run(generated_dir: str | Path, reference_dir: str | Path, storyboard_dir: str | Path, out_dir: str | Path,
        split: str = "test", embedder: Embedder | None = None, seed: int = 0, label: str = "generated",
        protocol: str | None = None) -> dict:
    """Evaluate and write ``metrics.json``, ``metrics.csv`` and ``report.md`` into ``out_dir``.

    ``protocol`` None: the one the generated folder was sampled under; another than that is refused.
    """
    out_dir = Path(out_dir)
    sampled, protocol_seed = sampled_protocol(Path(generated_dir))
    if protocol is not None and protocol != sampled:
        raise InputFormatError(f"{generated_dir}: was sampled under the {sampled} protocol; evaluate it with "
                               f"--protocol {sampled}, or sample again with `s2c sample --protocol {protocol}`")
    inputs = load_inputs(Path(generated_dir), Path(reference_dir), Path(storyboard_dir), split)
    per_clip, aggregate = evaluate_rows(inputs, embedder, seed, sampled, protocol_seed)
    out_dir.mkdir(parents=True, exist_ok=True)
    names = {"generated": label, "ground_truth": "ground truth"}
    atomic_write_json(out_dir / "metrics.json", {"split": split, "generated": str(generated_dir),
                                                 "reference": str(reference_dir), "storyboard": str(storyboard_dir),
                                                 "protocol": sampled, "protocol_seed": protocol_seed,
                                                 "aggregate": {names[k]: v for k, v in aggregate.items()},
                                                 "per_clip": {names[k]: v for k, v in per_clip.items()}})
    rows = {names[k]: v for k, v in aggregate.items()}
    how = ""
    if sampled == "cross":
        how = (f" (Cross protocol: each clip conditioned on the trajectories of one joint subset, seed "
               f"{protocol_seed}; trajectory errors over all joints at the constrained frames)")
    write_report(out_dir, rows, title=f"Evaluation on the {split} split{how}", notes=protocol_notes(rows))
    return aggregate
