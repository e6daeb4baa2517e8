"""Benchmark: forward + backward of every guidance energy (Supp. S2.5), batched vs per-frame loops.

What it does, in one run:

1. Realistic inputs from the project's own chain: ``s2c synth`` CORE4D-format data ->
   ``s2c ingest`` (120-frame windows, object table with 32³ SDF grids) -> the storyboard
   synthesis of Supp. S4.1 for every batch entry (its own seed, so every entry has its own
   drawn strokes). The batch (``--clips``, default 64) cycles through the ingested windows:
   2 humans × 120 frames × 1 object each, 3, 4 or 5 keyframes (``frames_per_keyframe`` 40,
   30, 24 in turn), 6 trajectory joints per human drawn as 1–3 strokes of ~50 vertices (the
   storyboard defaults otherwise).
   * "Decoded" motion = ground truth + temporally smooth noise (as mid-way through sampling),
     feet lowered 1 cm: positions, global 6D rotations, object poses and anchors, all leaves
     with gradients.
   * 3D proxies (K̂_3D, T̂_3D and the per-frame lifts of S16/S17) = ground truth + noise.
   * Interaction pairs designated from the ground truth: wrist–handle-anchor and
     wrist–object-surface contact pairs (active where the ground truth is within 10 cm /
     5 cm), cross-human wrist–wrist and pelvis–pelvis spacing pairs (active where the ground
     truth is farther apart than 2 m_sp s_3D); 256 object surface samples from the decimated
     mesh; the 4 lowest box corners of each object are its support anchors.
   * Flow time t ~ U(0.05, 0.95) and a random CTMC occupancy π_t per clip (S45 gate).
2. ``batched``: the library (``sketch2colab.models.energies``): gates S14–S19, E_key^2D/3D,
   E_tr^2D/3D, E_cnt/E_sp, E_pen, E_foot, E_gnd, E_sm, the CTMC gate and the weighted total
   (S50–S52, S29, S45), then ``backward`` of Σ_clips total to every decoded tensor.
3. ``loop reference`` (``energies_reference.py``): the same math written plainly, looping
   over clips, frames, keyframes, trajectories, pairs, humans and objects; it vectorises only
   within one item (the 22 joints of a pose, the segments of one polyline, the samples of one
   body), and runs ``backward`` clip by clip (the same gradient; one clip's graph in memory).
4. Agreement: max |difference| of every per-clip energy and of every gradient, on the timed
   inputs, then in float64 on ``--check-clips`` clips pushed into a stress case where every
   term is non-zero (bodies interpenetrating, spacing margin m_sp = 2).
5. Timing: the median of ``--repeats`` batched passes (after 2 warm-up passes) and of
   ``--ref-repeats`` reference passes, each forward + backward; prints ms and the ratio.

Threads: ``torch.set_num_threads(--threads)`` for both (default 1). On a machine whose cores
are busy with other work, more intra-op threads can be much slower, not faster: every
parallel op waits for its slowest, descheduled thread.

Usage: ``python benchmarks/energies.py [--clips 64] [--threads 1] [--repeats 5]
[--check-clips 8] [--workdir DIR]``.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from sketch2colab.datasets.motion import MotionClip
from sketch2colab.datasets.motion_shards import load_motion_folder, load_motion_objects
from sketch2colab.datasets.object_table import ObjectRecord
from sketch2colab.datasets.synth.generate import SynthConfig, run as run_synth
from sketch2colab.models import energies as E
from sketch2colab.pipelines import ingest
from sketch2colab.storyboard.synthesize import StoryboardConfig, synthesize_storyboard

sys.path.insert(0, str(Path(__file__).resolve().parent))
from energies_reference import prepare_reference, reference_forward_backward  # noqa: E402

MOTION = ("positions", "rotations_6d", "object_poses", "anchors")
WRISTS = (20, 21)
HANDLE_ANCHORS = (8, 9)  # datasets/anchors.py: 8 box corners, then 2 handles
SURFACE_SAMPLES = 256
CONTACT_ANCHOR_M, CONTACT_SURFACE_M = 0.10, 0.05
FRAMES_PER_KEYFRAME = (40.0, 30.0, 24.0)


def build_clips(work: Path, sequences: int,
                stride: int) -> tuple[list[MotionClip], dict[str, ObjectRecord]]:
    """synth (CORE4D format) -> ingest; returns the 120-frame windows and the object table."""
    if not (work / "motion" / "meta" / "info.json").is_file():
        run_synth(SynthConfig(clips=sequences, seed=0, format="core4d"), work / "raw")
        from sketch2colab.datasets.core4d import Core4DSource
        ingest.run(Core4DSource(work / "raw" / "core4d"), work / "motion",
                   ingest.IngestConfig(clip_frames=120, stride=stride))
    clips = [c for c in load_motion_folder(work / "motion")
             if c.num_humans == 2 and c.num_objects == 1]
    return clips, load_motion_objects(work / "motion")


def _smooth_noise(rng: np.random.Generator, shape: tuple[int, ...], sigma: float,
                  axis: int) -> np.ndarray:
    """Gaussian noise box-filtered over 5 samples along ``axis`` (std ≈ sigma)."""
    raw = rng.normal(0.0, sigma * np.sqrt(5.0), size=shape)
    kernel = np.ones(5) / 5.0
    return np.apply_along_axis(lambda x: np.convolve(x, kernel, mode="same"), axis, raw)


def clip_inputs(clip: MotionClip, record: ObjectRecord, seed: int, cfg: E.EnergyConfig) -> dict:
    """One batch entry: ground truth, its storyboard and designated pairs (numpy, unpadded)."""
    rng = np.random.default_rng(seed)
    per_keyframe = FRAMES_PER_KEYFRAME[seed % len(FRAMES_PER_KEYFRAME)]  # K = 3, 4, 5 at N = 120
    config = StoryboardConfig.from_dict({"keyframes": {"frames_per_keyframe": per_keyframe}})
    sb = synthesize_storyboard(clip, {record.asset.name: record.asset}, config, seed)
    n = clip.num_frames
    gt = clip.positions.astype(np.float64)  # (H, N, 22, 3)
    trajectories = [dict(human=t.human, joint=t.joint, interval=tuple(t.active_interval),
                         strokes=[np.asarray(s, np.float64) for s in t.strokes],
                         points_3d=t.points_3d + rng.normal(0, 0.005, t.points_3d.shape),
                         lifted_frames=gt[t.human, :, t.joint] + rng.normal(0, 0.005, (n, 3)))
                    for t in sb.trajectories]
    s_3d = float(sb.s_3d)
    anchors = clip.object_anchors.astype(np.float64)  # (O, N, K_o, 3)
    anchor_pairs = []
    for h in range(2):
        for j in WRISTS:
            dist = [np.linalg.norm(gt[h, :, j] - anchors[0, :, a], axis=-1) for a in HANDLE_ANCHORS]
            a = int(np.argmin([d.mean() for d in dist]))
            anchor_pairs.append((h, j, 0, HANDLE_ANCHORS[a], dist[a] < CONTACT_ANCHOR_M))
    grid = E.sdf_grids_from_records([[record]], dtype=torch.float64)
    wrists = torch.tensor(gt[None])
    surface_rows = torch.tensor([[[h, j, 0] for h in range(2) for j in WRISTS]])
    poses = torch.tensor(clip.object_poses[None], dtype=torch.float64)
    surface = E.joint_surface_distances(wrists, poses, grid, surface_rows)[0].numpy()  # (4, N)
    surface_pairs = [(h, j, 0, surface[i] < CONTACT_SURFACE_M)
                     for i, (h, j, _) in enumerate(surface_rows[0].tolist())]
    spacing_pairs = [(0, ja, 1, jb, np.linalg.norm(gt[0, :, ja] - gt[1, :, jb], axis=-1)
                      > 2 * cfg.m_sp * s_3d)
                     for ja, jb in ((20, 20), (21, 21), (20, 21), (21, 20), (0, 0))]
    support = np.zeros(len(record.asset.anchors), bool)
    support[np.argsort(record.asset.anchors[:8, 1])[:4]] = True
    occupancy = rng.dirichlet(np.ones(3))
    return dict(
        gt=dict(positions=gt, rotations_6d=clip.rotations_6d.astype(np.float64),
                object_poses=clip.object_poses.astype(np.float64), anchors=anchors),
        locations=sb.keyframe_locations.astype(np.float64),
        keyposes_2d=sb.keyposes_2d.astype(np.float64),
        visibility=sb.keypose_visibility,
        keyposes_3d=sb.keyposes_3d + rng.normal(0.0, 0.01, sb.keyposes_3d.shape),
        trajectories=trajectories, intrinsics=sb.camera.intrinsics,
        world_to_camera=sb.camera.world_to_camera,
        s_2d=float(sb.s_2d), s_3d=s_3d, anchor_pairs=anchor_pairs, surface_pairs=surface_pairs,
        spacing_pairs=spacing_pairs,
        objects=[dict(sdf=record.sdf, origin=record.sdf_origin, voxel=float(record.sdf_voxel_size),
                      surface=E.sample_object_surface(record.decimated_vertices,
                                                      record.decimated_faces, SURFACE_SAMPLES, rng),
                      support=support)],
        t=float(rng.uniform(0.05, 0.95)), occupancy=occupancy, w_cnt=1.0, w_hold=0.5,
        noise_seed=seed,
    )


def decoded_motion(entries: list[dict], dtype: torch.dtype) -> dict[str, torch.Tensor]:
    """(B, ...) leaf tensors of the "decoded" motion: ground truth + smooth noise."""
    out: dict[str, list[np.ndarray]] = {name: [] for name in MOTION}
    for entry in entries:
        rng = np.random.default_rng(10_000 + entry["noise_seed"])
        gt = entry["gt"]
        pos = gt["positions"] + _smooth_noise(rng, gt["positions"].shape, 0.015, 1)
        pos[..., 1] -= 0.01
        poses = gt["object_poses"].copy()
        poses[..., :3] += _smooth_noise(rng, poses[..., :3].shape, 0.01, 1)
        out["positions"].append(pos)
        rot = gt["rotations_6d"]
        out["rotations_6d"].append(rot + _smooth_noise(rng, rot.shape, 0.02, 1))
        out["object_poses"].append(poses)
        out["anchors"].append(gt["anchors"] + _smooth_noise(rng, gt["anchors"].shape, 0.01, 1))
    return {k: torch.tensor(np.stack(v), dtype=dtype).requires_grad_() for k, v in out.items()}


def _pad(arrays: list[np.ndarray], length: int, axis: int, value: float = 0.0) -> np.ndarray:
    widths = [[(0, 0)] * a.ndim for a in arrays]
    for w, a in zip(widths, arrays):
        w[axis] = (0, length - a.shape[axis])
    return np.stack([np.pad(a, w, constant_values=value) for a, w in zip(arrays, widths)])


def _polyline(strokes: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Strokes -> one vertex list (V, D) and its segment mask (V − 1,) with breaks False."""
    vertices = np.concatenate(strokes)
    mask = np.concatenate([np.r_[np.ones(len(s) - 1, bool), False] for s in strokes])[:-1]
    return vertices, mask


def batch_conditions(entries: list[dict], dtype: torch.dtype) -> dict:
    """The storyboard conditions and pairs of all entries as padded (B, ...) tensors."""
    b, n = len(entries), entries[0]["gt"]["positions"].shape[1]
    k = max(len(e["locations"]) for e in entries)
    jt = max(sum(t["human"] == h for t in e["trajectories"]) for e in entries for h in range(2))
    polys = [[[None] * jt for _ in range(2)] for _ in entries]
    for i, e in enumerate(entries):
        slot = [0, 0]
        for t in e["trajectories"]:
            polys[i][t["human"]][slot[t["human"]]] = t
            slot[t["human"]] += 1
    v2 = max(sum(len(s) for s in t["strokes"]) for e in entries for t in e["trajectories"])
    v3 = max(len(t["points_3d"]) for e in entries for t in e["trajectories"])
    shape = (b, 2, jt)
    joints, tmask = np.zeros(shape, np.int64), np.zeros(shape, bool)
    intervals = np.zeros(shape + (2,))
    poly2, seg2 = np.zeros(shape + (v2, 2)), np.zeros(shape + (v2 - 1,), bool)
    poly3, seg3 = np.zeros(shape + (v3, 3)), np.zeros(shape + (v3 - 1,), bool)
    frames = np.zeros(shape + (n, 3))
    for i in range(b):
        for h in range(2):
            for s, t in enumerate(polys[i][h]):
                if t is None:
                    continue
                joints[i, h, s], tmask[i, h, s] = t["joint"], True
                intervals[i, h, s] = t["interval"]
                vertices, mask = _polyline(t["strokes"])
                poly2[i, h, s, :len(vertices)], seg2[i, h, s, :len(mask)] = vertices, mask
                poly3[i, h, s, :len(t["points_3d"])] = t["points_3d"]
                seg3[i, h, s, :len(t["points_3d"]) - 1] = True
                frames[i, h, s] = t["lifted_frames"]
    tensor = lambda x: torch.tensor(np.asarray(x), dtype=dtype)  # noqa: E731
    boolean = lambda x: torch.tensor(np.asarray(x), dtype=torch.bool)  # noqa: E731

    def pairs(name: str, width: int) -> tuple[torch.Tensor, torch.Tensor]:
        rows = torch.tensor([[p[:width] for p in e[name]] for e in entries])
        return rows, boolean([[p[width] for p in e[name]] for e in entries])

    anchor_pairs, anchor_active = pairs("anchor_pairs", 4)
    surface_pairs, surface_active = pairs("surface_pairs", 3)
    spacing_pairs, spacing_active = pairs("spacing_pairs", 4)
    records = [e["objects"] for e in entries]
    grids = E.SDFGrid(tensor([[o["sdf"] for o in r] for r in records]),
                      tensor([[o["origin"] for o in r] for r in records]),
                      tensor([[o["voxel"] for o in r] for r in records]))
    return dict(
        locations=tensor(_pad([e["locations"] for e in entries], k, 0)),
        keyframe_mask=boolean(_pad([np.ones(len(e["locations"]), bool) for e in entries], k, 0)),
        keyposes_2d=tensor(_pad([e["keyposes_2d"] for e in entries], k, 0)),
        visibility=boolean(_pad([e["visibility"] for e in entries], k, 0)),
        keyposes_3d=tensor(_pad([e["keyposes_3d"] for e in entries], k, 0)),
        joints=torch.tensor(joints), trajectory_mask=boolean(tmask), intervals=tensor(intervals),
        polylines_2d=tensor(poly2), segments_2d=boolean(seg2), polylines_3d=tensor(poly3),
        segments_3d=boolean(seg3), lifted_frames=tensor(frames),
        intrinsics=tensor([e["intrinsics"] for e in entries]),
        world_to_camera=tensor([e["world_to_camera"] for e in entries]),
        s_2d=tensor([e["s_2d"] for e in entries]), s_3d=tensor([e["s_3d"] for e in entries]),
        anchor_pairs=anchor_pairs, anchor_active=anchor_active, surface_pairs=surface_pairs,
        surface_active=surface_active, spacing_pairs=spacing_pairs, spacing_active=spacing_active,
        grids=grids, object_points=tensor([[o["surface"] for o in r] for r in records]),
        object_mask=torch.ones(b, 1, dtype=torch.bool),
        support_mask=boolean([[o["support"] for o in r] for r in records]),
        t=tensor([e["t"] for e in entries]), occupancy=tensor([e["occupancy"] for e in entries]),
        w_cnt=entries[0]["w_cnt"], w_hold=entries[0]["w_hold"],
    )


def batched_energies(m: dict[str, torch.Tensor], c: dict,
                     cfg: E.EnergyConfig) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """Every energy of the library on the whole batch; returns the (B,) total and the terms."""
    pos, n = m["positions"], m["positions"].shape[2]
    camera = (c["intrinsics"], c["world_to_camera"])
    time = E.time_gate(c["locations"], c["keyframe_mask"], n, cfg)  # (S14)
    quality_key = E.keyframe_quality_gate(c["keyposes_3d"], c["keyposes_2d"], c["s_2d"], *camera,
                                          cfg)  # (S16)
    w_key = E.keyframe_weights_2d(time, E.keyframe_frame_index(c["locations"], n), quality_key, cfg)
    path = E.path_gate(c["intervals"], n, cfg)  # (S15)
    quality_tr = E.trajectory_quality_gate(c["lifted_frames"], c["s_3d"], n, cfg)  # (S17)
    w_tr = E.trajectory_weights_2d(path, quality_tr, cfg)
    keys = (c["locations"], c["keyframe_mask"], c["visibility"])
    tr = (c["intervals"], c["trajectory_mask"])
    contact = torch.cat([
        E.joint_anchor_distances(pos, m["anchors"], c["anchor_pairs"]),
        E.joint_surface_distances(pos, m["object_poses"], c["grids"], c["surface_pairs"])], 1)
    terms = {
        "key_2d": E.keyframe_energy_2d(pos, c["keyposes_2d"], *keys, w_key, c["s_2d"], *camera),
        "key_3d": E.keyframe_energy_3d(pos, c["keyposes_3d"], *keys, c["s_3d"]),
        "tr_2d": E.trajectory_energy_2d(pos, c["joints"], c["polylines_2d"], c["segments_2d"], *tr,
                                        w_tr, c["s_2d"], *camera, cfg),
        "tr_3d": E.trajectory_energy_3d(pos, c["joints"], c["polylines_3d"], c["segments_3d"], *tr,
                                        c["s_3d"], cfg),
        "cnt": E.contact_energy(contact, torch.cat([c["anchor_active"], c["surface_active"]], 1),
                                c["s_3d"], cfg),
        "sp": E.spacing_energy(E.joint_joint_distances(pos, c["spacing_pairs"]),
                               c["spacing_active"], c["s_3d"], cfg),
        "pen": E.penetration_energy(pos, c["s_3d"], m["object_poses"], c["object_points"],
                                    c["grids"], c["object_mask"], cfg),
        "foot": E.foot_skating_energy(pos, c["s_3d"], cfg),
        "gnd": E.ground_energy(pos, c["s_3d"], m["anchors"], c["support_mask"]),
        "sm": E.smoothness_energy(pos, c["s_3d"], m["rotations_6d"]),
    }
    gate = E.ctmc_contact_gate(c["occupancy"], c["w_cnt"], c["w_hold"])  # (S45)
    return E.total_energy(terms, c["t"], cfg, gate), terms


def forward_backward(fn: Callable, motion: dict[str, torch.Tensor]) -> tuple[torch.Tensor, dict]:
    """One timed unit: energies, then backward of Σ_clips total into every motion tensor."""
    for tensor in motion.values():
        tensor.grad = None
    total, terms = fn()
    total.sum().backward()
    return total.detach(), {k: v.detach() for k, v in terms.items()}


def timed(fn: Callable, repeats: int) -> tuple[list[float], tuple]:
    times, result = [], None
    for _ in range(repeats):
        start = time.perf_counter()
        result = fn()
        times.append(time.perf_counter() - start)
    return times, result


def max_abs(a: torch.Tensor, b: torch.Tensor) -> float:
    return float((a.double() - b.double()).abs().max())


def print_agreement(title: str, batched: tuple, reference: tuple, motion: dict,
                    ref_motion: dict) -> None:
    """Max |batched − reference| of every per-clip energy and of every gradient."""
    (total, terms), (ref_total, ref_terms) = batched, reference
    print(f"\nagreement, {title} (max |batched - reference| over clips; reference range):")
    for name in E.TERM_NAMES + ("total",):
        a, r = (total, ref_total) if name == "total" else (terms[name], ref_terms[name])
        print(f"  E {name:7s} {max_abs(a, r):.3e}   [{float(r.min()):.4g}, {float(r.max()):.4g}]")
    for name in MOTION:
        g, rg = motion[name].grad, ref_motion[name].grad
        print(f"  grad {name:13s} {max_abs(g, rg):.3e}   (max |grad| {float(rg.abs().max()):.4g})")


def stress_check(entries: list[dict], cfg: E.EnergyConfig) -> None:
    """float64 agreement where every term is active: bodies pushed together, wide spacing margin.

    Human 1 is moved 60 % of the way towards human 0 (capsule bodies interpenetrate, so the
    human–human broadphase has work) and m_sp = 2 (s_3D units) makes the spacing pairs bind.
    """
    stress = replace(cfg, m_sp=2.0)
    conditions = batch_conditions(entries, torch.float64)
    motion = decoded_motion(entries, torch.float64)
    with torch.no_grad():
        pos = motion["positions"]
        pos[:, 1] -= 0.6 * (pos[:, 1, :, :1] - pos[:, 0, :, :1])  # (B, N, 1, 3) pelvis offsets
    ref_motion = {k: v.detach().clone().requires_grad_() for k, v in motion.items()}
    batched = forward_backward(lambda: batched_energies(motion, conditions, stress), motion)
    ref_inputs = prepare_reference(entries, torch.float64)
    reference = reference_forward_backward(ref_motion, ref_inputs, stress)
    print_agreement(f"float64 stress check on {len(entries)} clips (bodies overlapping, m_sp = 2)",
                    batched, reference, motion, ref_motion)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--clips", type=int, default=64)
    parser.add_argument("--threads", type=int, default=1,
                        help="torch.set_num_threads for both implementations")
    parser.add_argument("--repeats", type=int, default=5, help="timed batched passes")
    parser.add_argument("--ref-repeats", type=int, default=1, help="timed reference passes")
    parser.add_argument("--check-clips", type=int, default=8,
                        help="clips of the float64 stress check (0: skip)")
    parser.add_argument("--sequences", type=int, default=8, help="synthetic CORE4D sequences")
    parser.add_argument("--stride", type=int, default=20, help="ingest window stride, frames")
    parser.add_argument("--dtype", choices=("float32", "float64"), default="float32")
    parser.add_argument("--workdir", type=Path, default=None,
                        help="keep (and reuse) the synth + ingest output here")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    dtype = getattr(torch, args.dtype)
    cfg = E.DEFAULT_CONFIG
    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        clips, objects = build_clips(args.workdir or Path(tmp), args.sequences, args.stride)
        chosen = [clips[i % len(clips)] for i in range(args.clips)]
        entries = [clip_inputs(clip, objects[clip.object_names[0]], seed=i, cfg=cfg)
                   for i, clip in enumerate(chosen)]
        setup = time.perf_counter() - start
    conditions = batch_conditions(entries, dtype)
    motion = decoded_motion(entries, dtype)
    ref_motion = {k: v.detach().clone().requires_grad_() for k, v in motion.items()}
    ref_inputs = prepare_reference(entries, dtype)
    b, h, n = motion["positions"].shape[:3]
    counts = conditions["keyframe_mask"].sum(1)
    print(f"torch {torch.__version__}, torch.get_num_threads() = {torch.get_num_threads()}, "
          f"dtype {args.dtype}")
    print(f"batch: {b} clips x {n} frames x {h} humans x {motion['object_poses'].shape[1]} object "
          f"({len(clips)} distinct ingested windows; inputs built in {setup:.1f} s)")
    print(f"storyboards: {int(counts.min())}-{int(counts.max())} keyframes, "
          f"{conditions['trajectory_mask'].shape[2]} trajectories per human, "
          f"{int(conditions['segments_2d'].sum())} drawn segments in all; "
          f"{conditions['anchor_pairs'].shape[1] + conditions['surface_pairs'].shape[1]} contact + "
          f"{conditions['spacing_pairs'].shape[1]} spacing pairs per clip")

    def run_batched() -> tuple:
        return forward_backward(lambda: batched_energies(motion, conditions, cfg), motion)

    timed(run_batched, 2)  # warm-up
    batched_times, batched = timed(run_batched, args.repeats)
    ref_times, reference = timed(lambda: reference_forward_backward(ref_motion, ref_inputs, cfg),
                                 args.ref_repeats)
    print_agreement(f"{args.dtype}, timed inputs", batched, reference, motion, ref_motion)
    if args.check_clips > 0:
        stress_check(entries[:args.check_clips], cfg)

    batched_ms = 1e3 * statistics.median(batched_times)
    ref_ms = 1e3 * statistics.median(ref_times)
    print(f"\nforward + backward, all energies, {b} clips, {torch.get_num_threads()} thread(s):")
    print(f"  batched (library)          {batched_ms:10.1f} ms  (median of {args.repeats}; "
          f"min {1e3 * min(batched_times):.1f} ms, max {1e3 * max(batched_times):.1f} ms)")
    print(f"  per-frame loop reference   {ref_ms:10.1f} ms  (median of {args.ref_repeats})")
    print(f"  ratio reference / batched: {ref_ms / batched_ms:.1f}x  (target >= 50x)")


if __name__ == "__main__":
    main()
