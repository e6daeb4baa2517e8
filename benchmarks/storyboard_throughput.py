"""Storyboard synthesis throughput on one core (issue 3 "Scale and speed"; Supp. S4.1).

Builds its own input — the built-in generator's CORE4D-format sequences, ingested into 120-frame
motion shards in a temporary folder (or ``--motion DIR``) — and prints:

1. clips/s on one core for the default ``StoryboardConfig`` (120 frames, 2 humans, 1 object,
   the keyframe count K of Supp. S4.1, 64×64 silhouettes, no preview images), with the time
   per step: camera, keyframes (events + selection), keyposes, trajectories, perturbations,
   silhouettes, scales and serialisation (``write_storyboard_shard``: the Arrow table with
   PNG silhouettes, written as a Parquet shard of ~64 clips, as the stage does). The target
   is >= 200 clips/s; the same pipeline with ``silhouettes.renderer = "opencv"`` (the
   previous default) is measured in the same run, interleaved, as the baseline;
2. the silhouette renderers' ms per silhouette side by side, on the built-in meshes and on a
   256-face mesh (the ``max_faces`` budget real meshes are decimated to);
3. the storyboard stage end to end (``storyboard_stage.run``, one worker: read motion shards,
   synthesise, write shards), wall clips/s.

"One core": BLAS/OpenMP/torch/OpenCV threads are set to 1 and the process is pinned to one CPU.
Throughput is 1 / (CPU seconds per clip) of this process (``time.process_time``): less
sensitive than wall time to other processes on the machine, though not immune (shared caches,
the hypervisor); wall-clock figures are printed next to it. Each figure is the best of
``--repeats`` repeats of ``--passes`` passes over the clips.

Usage: ``python benchmarks/storyboard_throughput.py [--motion DIR] [--sequences 8] [--passes 16] [--repeats 5]``
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS"):
    os.environ[_var] = "1"  # before numpy is imported
os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

import argparse  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402
import trimesh  # noqa: E402

from sketch2colab.datasets.motion import MotionClip  # noqa: E402
from sketch2colab.datasets.motion_shards import motion_shard_paths  # noqa: E402
from sketch2colab.datasets.shard_folder import clip_seed  # noqa: E402
from sketch2colab.pipelines import storyboard_stage  # noqa: E402
from sketch2colab.storyboard import silhouettes  # noqa: E402
from sketch2colab.storyboard.camera import fit_camera_to_clip  # noqa: E402
from sketch2colab.storyboard.shards import write_storyboard_shard  # noqa: E402
from sketch2colab.storyboard.synthesize import StoryboardConfig, synthesize_storyboard  # noqa: E402

TARGET_CLIPS_PER_S = 200.0
SHARD_CLIPS = 64  # serialise in shards of about this many clips (storyboard shards' row group)
STEPS = ("camera", "keyframes", "keyposes", "trajectories", "perturbations", "silhouettes",
         "scales", "serialisation")


def one_core() -> str:
    """Single-threaded libraries, process pinned to one CPU; returns a description."""
    torch.set_num_threads(1)
    cv2.setNumThreads(1)
    cpus = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
    if cpus:
        os.sched_setaffinity(0, {cpus[-1]})
        return f"pinned to CPU {cpus[-1]} of {len(cpus)}; torch/OpenCV/BLAS threads = 1"
    return "threads = 1 (no CPU pinning on this platform)"


def build_motion_folder(root: Path, sequences: int, seed: int) -> Path:
    """Built-in generator (CORE4D format) -> ingest with the default 120-frame clips."""
    from sketch2colab.datasets.core4d import Core4DSource
    from sketch2colab.datasets.synth.generate import SynthConfig, run as run_synth
    from sketch2colab.pipelines.ingest import IngestConfig, run as run_ingest

    raw = run_synth(SynthConfig(clips=sequences, seed=seed, format="core4d"), root / "raw")[0]
    config = IngestConfig()
    run_ingest(Core4DSource(raw, split_mode=config.split_mode, split_seed=config.seed),
               root / "motion", config)
    return root / "motion"


def load_clips(motion_dir: Path) -> tuple[list[MotionClip], storyboard_stage.ObjectMeshes]:
    clips = []
    for path in motion_shard_paths(motion_dir):
        rel = path.relative_to(motion_dir).as_posix()
        clips += [c for c in storyboard_stage.read_motion_shard(path, rel) if isinstance(c, MotionClip)]
    return clips, storyboard_stage._objects(motion_dir)


def serialise(boards: list, splits: list[str], path: Path) -> None:
    """A shard write, as the stage does it: Arrow table with PNG silhouettes -> Parquet file."""
    write_storyboard_shard(path, boards, splits)


def one_pass_set(clips, objects, config: StoryboardConfig, passes: int, scratch: Path) -> dict:
    """CPU and wall seconds per clip, and per-step CPU seconds per clip, over ``passes``
    passes (seeds differ per pass), written in shards of ~``SHARD_CLIPS`` clips."""
    full, decimated = objects
    steps: dict[str, float] = {}
    boards: list = []
    cpu0, wall0 = time.process_time(), time.perf_counter()
    for p in range(passes):
        boards += [synthesize_storyboard(c, full, config, clip_seed(p, c.clip_id), decimated, steps)
                   for c in clips]
        if len(boards) >= SHARD_CLIPS or p == passes - 1:
            t0 = time.thread_time()
            serialise(boards, ["train"] * len(boards), scratch / "shard-00000.parquet")
            steps["serialisation"] = steps.get("serialisation", 0.0) + time.thread_time() - t0
            boards = []
    n = passes * len(clips)
    return {"cpu": (time.process_time() - cpu0) / n, "wall": (time.perf_counter() - wall0) / n,
            "steps": {k: v / n for k, v in steps.items()}}


def measure_pipelines(clips, objects, configs: dict[str, StoryboardConfig], passes: int,
                      repeats: int, scratch: Path) -> dict[str, dict]:
    """Best-of-``repeats`` :func:`one_pass_set` per config, the configs interleaved in every
    repeat so that a change of machine load affects them alike."""
    best: dict[str, dict] = {}
    for _ in range(repeats):
        for name, config in configs.items():
            result = one_pass_set(clips, objects, config, passes, scratch)
            if name not in best or result["cpu"] < best[name]["cpu"]:
                best[name] = result
    return best


def renderer_cases(clips, objects, internal: int) -> dict[str, list[tuple]]:
    """(posed vertices (4, V, 3), mesh, internal-raster camera) per clip; plus a 256-face torus."""
    full, decimated = objects
    cases = []
    for clip in clips:
        camera = silhouettes.scaled_camera(
            fit_camera_to_clip(clip, StoryboardConfig().camera, np.random.default_rng(0)), internal)
        mesh = silhouettes.clip_meshes(clip.object_names[:1], full, decimated, 256)[0]
        frames = np.linspace(0, clip.num_frames - 1, 4).astype(int)
        quats = clip.object_poses[0, frames, 3:].astype(np.float64)
        rot = trimesh.transformations.quaternion_matrix  # (w, x, y, z), scalar first
        rotations = np.stack([rot(q)[:3, :3] for q in quats])
        verts = silhouettes.posed_points(mesh.vertices, rotations, clip.object_poses[0, frames, :3])
        cases.append((verts, mesh, camera))
    torus = trimesh.creation.torus(0.3, 0.1)
    mesh = silhouettes.prepare_mesh("bench-torus", np.asarray(torus.vertices), np.asarray(torus.faces), 256)
    verts0, _, camera0 = cases[0]
    centre = verts0.mean(1)                                                      # (4, 3)
    spin = np.stack([trimesh.transformations.rotation_matrix(0.4 * k, [0, 1, 1])[:3, :3] for k in range(4)])
    return {"built-in meshes": cases,
            f"{len(mesh.faces)}-face torus": [(silhouettes.posed_points(mesh.vertices, spin, centre),
                                               mesh, camera0)]}


def measure_renderer(name: str, cases: list[tuple], repeats: int, min_seconds: float) -> float | None:
    """Best-of-``repeats`` CPU ms per silhouette; None when the renderer cannot run here."""
    if name == "pyrender" and silhouettes.pyrender_unavailable():
        return None
    render = silhouettes.RENDERERS[name]
    render(*cases[0])
    per_pass = sum(len(c[0]) for c in cases)
    best = float("inf")
    for _ in range(repeats):
        count, cpu0 = 0, time.process_time()
        while True:
            for case in cases:
                render(*case)
            count += per_pass
            if time.process_time() - cpu0 >= min_seconds:
                break
        best = min(best, (time.process_time() - cpu0) / count * 1e3)
    return best


def measure_stage(motion_dir: Path, out_root: Path, clips: int) -> float:
    """Wall clips/s of ``storyboard_stage.run`` with one worker, into a fresh folder (after a
    first run that pays the one-off imports)."""
    storyboard_stage.run(motion_dir, out_root / "sb-warm", StoryboardConfig(), workers=1, seed=0)
    t0 = time.perf_counter()
    storyboard_stage.run(motion_dir, out_root / "sb", StoryboardConfig(), workers=1, seed=0)
    return clips / (time.perf_counter() - t0)


def describe_input(clips, boards) -> str:
    frames = sorted({c.num_frames for c in clips})
    humans = sorted({c.num_humans for c in clips})
    objects = sorted({c.num_objects for c in clips})
    keyframes = sorted({b.num_keyframes for b in boards})
    sizes = sorted({b.silhouettes.shape[2:] for b in boards})
    return (f"{len(clips)} clips: frames {frames}, humans {humans}, objects {objects}, "
            f"keyframes {keyframes}, silhouettes {sizes}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--motion", type=Path, help="an existing motion folder (default: build one)")
    parser.add_argument("--sequences", type=int, default=8, help="generated sequences (default 8)")
    parser.add_argument("--passes", type=int, default=16, help="passes over the clips per repeat")
    parser.add_argument("--repeats", type=int, default=5, help="repeats; the best is reported")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    print(one_core())
    with tempfile.TemporaryDirectory(prefix="s2c-bench-") as tmp:
        motion_dir = args.motion or build_motion_folder(Path(tmp), args.sequences, args.seed)
        clips, objects = load_clips(motion_dir)
        default = StoryboardConfig()
        baseline = StoryboardConfig.from_dict({"silhouettes": {"renderer": "opencv"}})
        scratch = Path(tmp)
        configs = {"default": default, "baseline": baseline}
        measure_pipelines(clips, objects, configs, 1, 1, scratch)               # warm caches
        best = measure_pipelines(clips, objects, configs, args.passes, args.repeats, scratch)
        ours, base = best["default"], best["baseline"]
        boards = [synthesize_storyboard(c, *objects[:1], default, 0, objects[1]) for c in clips]
        print(f"input: {describe_input(clips, boards)}")
        print(f"\n1. storyboard synthesis + serialisation, default config "
              f"(renderer {default.silhouettes.renderer!r}), best of {args.repeats} x "
              f"{args.passes * len(clips)} clips")
        print(f"   {1 / ours['cpu']:8.1f} clips/s per core (CPU time)   "
              f"{1 / ours['wall']:8.1f} clips/s wall   target {TARGET_CLIPS_PER_S:.0f}: "
              f"{'MET' if 1 / ours['cpu'] >= TARGET_CLIPS_PER_S else 'NOT MET'} "
              f"({(1 / ours['cpu']) / TARGET_CLIPS_PER_S:.2f}x)")
        print(f"   baseline, renderer 'opencv' (same run): {1 / base['cpu']:8.1f} clips/s per core; "
              f"default / baseline = {base['cpu'] / ours['cpu']:.2f}x")
        print(f"   {'step':<15}{'ms/clip':>9}{'share':>8}   (CPU time of the step)")
        total = sum(ours["steps"].values())
        for step in STEPS:
            ms = ours["steps"].get(step, 0.0) * 1e3
            print(f"   {step:<15}{ms:9.3f}{ms / (total * 1e3):8.1%}")
        print(f"   {'sum':<15}{total * 1e3:9.3f}   (whole loop: {ours['cpu'] * 1e3:.3f} ms/clip CPU)")

        internal = default.silhouettes.internal_size
        print(f"\n2. silhouette renderers, CPU ms per silhouette at the internal {internal} px raster "
              f"(best of {args.repeats}); ratio = renderer / default")
        for label, cases in renderer_cases(clips, objects, internal).items():
            timings = {name: measure_renderer(name, cases, args.repeats, 0.3)
                       for name in silhouettes.RENDERERS}
            ref = timings[default.silhouettes.renderer]
            cells = "   ".join(f"{name} {ms:.4f} ms ({ms / ref:.2f}x)" if ms is not None
                               else f"{name} unavailable" for name, ms in timings.items())
            print(f"   {label:<18} {cells}")

        rate = measure_stage(motion_dir, Path(tmp), len(clips))
        print(f"\n3. storyboard stage end to end (read + synthesise + write {len(clips)} clips, "
              f"one worker, includes fixed per-run costs): {rate:.1f} clips/s wall")


if __name__ == "__main__":
    main()
