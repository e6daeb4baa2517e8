"""How much the built-in generator's people move like real people (issue 12).

Generates ``--sequences`` sequences per format with ``s2c synth`` (the real ``run``), reads
the files back, and prints the figures below next to real InterHuman's, taken from InterGen's
published statistics (``intergen_reference.py``: what they are and how InterGen's loader
processes a sequence; ``--intergen-stats DIR`` recomputes them from ``global_mean.npy`` and
``global_std.npy`` in DIR instead of the embedded, rounded copy).

InterHuman format (the files ``motions_processed/person*/<id>.npy``, processed as InterGen
does, mirrored copies included):

1. per-joint velocity std, cm per frame at 30 fps: for each joint the mean over x, y, z of
   the std of ``p[n+1] - p[n]`` pooled over all frames and people, and its ratio to real
   (goal 0.7-1.5 for every joint);
2. foot contact: the share of frames with InterGen's contact flag set, averaged over its
   four flags (ankles and feet joints; definition in ``intergen_reference.py``: displacement
   below 3.16 cm per frame and height below 12 cm / 5 cm), goal 55-75 %, with the heights
   taken two ways: after InterGen's floor at the lowest joint (exactly its processing), and
   above the floor the generated people stand on (the soles at y = 0; the toe joints sit
   about 3 cm above it). Clean generated data re-floored at its lowest joint has its
   standing toes at 0, while in the real statistics the feet joints average 5.7 cm (toe)
   and 10.9 cm (ankle): the real data's lowest joint lies well below where standing toes
   are, so the second way compares heights as the real data has them;
3. mean joint heights (m) and the pelvis's mean canonical z / xz std (forward travel);
4. local rotations: per joint the mean std of the six 6D channels and its ratio to real, the
   number of the 126 channels whose std is below 1e-3 (frozen; goal 0), and the left
   shoulder's mean 6D (R11, R21; the issue's rest-twist check).

Both formats, through the toolkit's own loaders (CORE4D: joints floored at the sequence's
lowest joint, as ingest does; InterHuman: the loader's floor):

5. mean jerk: |third difference of the joint positions| x fps³ (m/s³), mean over joints,
   frames and people (no real reference: InterGen publishes no jerk);
6. foot-skate ratio: ``sketch2colab.models.metrics.foot_skate_ratio`` (toe joints below
   5 cm moving faster than 0.5 m/s), mean over sequences (goal <= 2 %);
7. scene types and distinct texts: InterHuman annotation lines, CORE4D action labels
   (goal >= 15 scene types and >= 100 distinct texts per format at 200 sequences);
8. generation time (wall and CPU seconds per sequence).

CORE4D rows 1-3 are shown for information, in the same units (velocities per 1/30 s,
contact limits at the same speed); real CORE4D figures are not published in this form.

Usage: ``python benchmarks/generator_realism.py [--sequences 200] [--seed 0]
[--intergen-stats DIR] [--keep DIR]``.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from intergen_reference import (JOINT_NAMES, canonical_rows, intergen_rows, mirrored,  # noqa: E402
                                real_figures, real_from_files)

from sketch2colab.datasets.core4d import Core4DSource  # noqa: E402
from sketch2colab.datasets.interhuman import InterHumanSource  # noqa: E402
from sketch2colab.datasets.rotations import R2six, global_to_local, six2R  # noqa: E402
from sketch2colab.datasets.synth.generate import (SynthConfig, core4d_scenario,  # noqa: E402
                                                  interhuman_scenario, run)
from sketch2colab.models.metrics import foot_skate_ratio  # noqa: E402

VELOCITY_GOAL = (0.7, 1.5)
CONTACT_GOAL = (0.55, 0.75)
SKATE_GOAL = 0.02
FROZEN_STD = 1e-3


def generate(out: Path, sequences: int, seed: int) -> dict[str, float]:
    """Write both formats under ``out``; returns wall and CPU seconds per sequence."""
    wall, cpu = time.perf_counter(), time.process_time()
    run(SynthConfig(clips=sequences, seed=seed, format="both"), out)
    per = 2 * sequences
    return {"wall": (time.perf_counter() - wall) / per, "cpu": (time.process_time() - cpu) / per}


def pooled(rows: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """Concatenate per-person rows along frames."""
    return {k: np.concatenate([r[k] for r in rows]) for k in rows[0]}


def interhuman_rows(root: Path, seed: int, refloor: bool = True) -> dict[str, np.ndarray]:
    """InterGen rows of every person of every sequence file, with mirrored copies."""
    rng = np.random.default_rng(seed)
    rows = []
    for path in sorted((root / "motions_processed" / "person1").glob("*.npy"), key=lambda p: int(p.stem)):
        for person in ("person1", "person2"):
            one = intergen_rows(np.load(path.parent.parent / person / path.name), rng, refloor)
            rows += [one, mirrored(one)]
    return pooled(rows)


def core4d_rows(clips: list, refloor: bool = True) -> dict[str, np.ndarray]:
    """The same rows for the CORE4D clips (15 fps; velocities per 1/30 s), mirrored too."""
    rows = []
    for clip in clips:
        for h in range(clip.num_humans):
            local = R2six(global_to_local(six2R(clip.rotations_6d[h].astype(np.float64))))
            one = canonical_rows(clip.positions[h], local[:, 1:], 30.0 / clip.fps, refloor)
            rows += [one, mirrored(one)]
    return pooled(rows)


def motion_figures(rows: dict[str, np.ndarray]) -> dict:
    """Rows 1-4 of the module docstring from pooled rows."""
    vel_std = rows["velocities"].std(axis=0).mean(axis=-1) * 100.0   # (22,) cm per frame
    rot_std = rows["rotations"].std(axis=0)                          # (21, 6)
    pelvis = rows["positions"][:, 0]
    return {"velocity_std_cm": vel_std, "mean_height_m": rows["positions"][..., 1].mean(0),
            "rotation_std": rot_std.mean(-1), "frozen_channels": int((rot_std < FROZEN_STD).sum()),
            "left_shoulder_6d": rows["rotations"][:, 15].mean(0),
            "contact": rows["contacts"].mean(0).reshape(2, 2).mean(0),
            "pelvis_mean_z": float(pelvis[:, 2].mean()),
            "pelvis_std_xz": (float(pelvis[:, 0].std()), float(pelvis[:, 2].std()))}


def loader_figures(clips: list) -> dict[str, float]:
    """Mean jerk (m/s³) and mean foot-skate ratio of whole loaded sequences, floored."""
    jerks, skates = [], []
    for clip in clips:
        pos = clip.positions.astype(np.float64)
        pos[..., 1] -= pos[..., 1].min()
        jerk = np.diff(pos, n=3, axis=1) * clip.fps ** 3
        jerks.append(np.linalg.norm(jerk, axis=-1).mean())
        skates.append(float(foot_skate_ratio(torch.from_numpy(pos[None]), clip.fps)[0]))
    return {"jerk": float(np.mean(jerks)), "skate": float(np.mean(skates)),
            "skate_max": float(np.max(skates))}


def texts_and_scenes(root: Path, sequences: int) -> dict[str, tuple[int, int]]:
    """(scene types, distinct texts) per format."""
    lines = set()
    for path in (root / "interhuman" / "annots").glob("*.txt"):
        lines.update(line.strip() for line in path.read_text().splitlines() if line.strip())
    labels = set(json.loads((root / "core4d" / "action_labels.json").read_text()).values())
    return {"interhuman": (len({interhuman_scenario(i) for i in range(sequences)}), len(lines)),
            "core4d": (len({core4d_scenario(i) for i in range(sequences)}), len(labels))}


def _flag(ok: bool) -> str:
    return "ok" if ok else "MISS"


def print_joint_table(gen: dict, core: dict, real: dict) -> None:
    """Velocity std, mean heights and rotation std per joint (rows 1, 3, 4)."""
    print("per joint: velocity std (cm/frame @30fps, mean of x,y,z)  |  mean height (m)  |  "
          "local rotation std (mean of 6D)")
    print(f"{'joint':12s} {'real':>5s} {'gen':>5s} {'ratio':>5s}      {'core4d':>6s} | {'real':>5s} "
          f"{'gen':>5s} {'core4d':>6s} | {'real':>5s} {'gen':>5s} {'ratio':>5s}")
    lo, hi = VELOCITY_GOAL
    for j, name in enumerate(JOINT_NAMES):
        r, g = real["velocity_std_cm"][j], gen["velocity_std_cm"][j]
        rot = "" if j == 0 else (f"{real['rotation_std'][j - 1]:5.3f} {gen['rotation_std'][j - 1]:5.3f} "
                                 f"{gen['rotation_std'][j - 1] / real['rotation_std'][j - 1]:5.2f}")
        print(f"{name:12s} {r:5.2f} {g:5.2f} {g / r:5.2f} {_flag(lo <= g / r <= hi):>4s} "
              f"{core['velocity_std_cm'][j]:6.2f} | {real['mean_height_m'][j]:5.3f} "
              f"{gen['mean_height_m'][j]:5.3f} {core['mean_height_m'][j]:6.3f} | {rot}")
    ratios = np.asarray(gen["velocity_std_cm"]) / np.asarray(real["velocity_std_cm"])
    print(f"velocity std ratio: min {ratios.min():.2f} max {ratios.max():.2f}, goal {lo}-{hi} for "
          f"every joint: {_flag(bool(((ratios >= lo) & (ratios <= hi)).all()))}")


def print_summary(gen: dict, core: dict, sole: dict, core_sole: dict, real: dict, loaded: dict,
                  counts: dict, timing: dict, sequences: int) -> None:
    """Rows 2-8 of the module docstring."""
    real_contact = float(np.mean(real["contact"]))
    print(f"\nfoot contact, InterGen's flag (ankles / feet joints): real {real_contact:.1%} "
          f"({real['contact'][0]:.1%} / {real['contact'][1]:.1%}); goal 55-75 %")
    for name, fig, core_fig in (("heights after InterGen's floor at the lowest joint", gen, core),
                                ("heights above the floor the people stand on", sole, core_sole)):
        contact = float(np.mean(fig["contact"]))
        print(f"  {name:52s}: generated {contact:.1%} ({fig['contact'][0]:.1%} / "
              f"{fig['contact'][1]:.1%}), core4d {float(np.mean(core_fig['contact'])):.1%}: "
              f"{_flag(CONTACT_GOAL[0] <= contact <= CONTACT_GOAL[1])}")
    print(f"  mean feet-joint heights (ankle, toe), real {real['mean_height_m'][7]:.3f}, "
          f"{real['mean_height_m'][10]:.3f} m; generated after the lowest-joint floor "
          f"{gen['mean_height_m'][7]:.3f}, {gen['mean_height_m'][10]:.3f}; above the floor "
          f"{sole['mean_height_m'][7]:.3f}, {sole['mean_height_m'][10]:.3f}")
    print(f"pelvis canonical z mean (m): real {real['pelvis_mean_z']:.3f}, generated "
          f"{gen['pelvis_mean_z']:.3f}; xz std real {real['pelvis_std_xz'][0]:.3f}/"
          f"{real['pelvis_std_xz'][1]:.3f}, generated {gen['pelvis_std_xz'][0]:.3f}/{gen['pelvis_std_xz'][1]:.3f}")
    print(f"frozen rotation channels (std < {FROZEN_STD:g}) of 126: generated "
          f"{gen['frozen_channels']} (real smallest std {real['rotation_std_min']:.4f}); goal 0: "
          f"{_flag(gen['frozen_channels'] == 0)}")
    shoulder, real_sh = gen["left_shoulder_6d"], real["left_shoulder_6d"]
    print(f"left shoulder mean 6D R11, R21: real {real_sh[3]:.2f}, {real_sh[5]:.2f}; generated "
          f"{shoulder[3]:.2f}, {shoulder[5]:.2f}")
    for fmt in ("interhuman", "core4d"):
        fig = loaded[fmt]
        scenes, texts = counts[fmt]
        print(f"{fmt:10s}: mean jerk {fig['jerk']:.1f} m/s^3 (no real reference); foot-skate ratio "
              f"mean {fig['skate']:.2%} max {fig['skate_max']:.2%} (goal <= 2 %: "
              f"{_flag(fig['skate'] <= SKATE_GOAL)}); scene types {scenes} (goal >= 15: {_flag(scenes >= 15)}); "
              f"distinct texts {texts} (goal >= 100 at 200 sequences: {_flag(texts >= 100)})")
    print(f"generation: {timing['wall']:.3f} s wall, {timing['cpu']:.3f} s CPU per sequence "
          f"({2 * sequences} sequences)")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--sequences", type=int, default=200, help="sequences per format")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--intergen-stats", type=Path, default=None,
                        help="folder with InterGen's global_mean.npy and global_std.npy")
    parser.add_argument("--keep", type=Path, default=None, help="generate here and keep it")
    args = parser.parse_args(argv)
    real = real_figures() if args.intergen_stats is None else real_from_files(
        str(args.intergen_stats / "global_mean.npy"), str(args.intergen_stats / "global_std.npy"))
    with tempfile.TemporaryDirectory() as tmp:
        root = args.keep or Path(tmp)
        timing = generate(root, args.sequences, args.seed)
        gen = motion_figures(interhuman_rows(root / "interhuman", args.seed))
        sole = motion_figures(interhuman_rows(root / "interhuman", args.seed, refloor=False))
        inter = InterHumanSource(root / "interhuman")
        inter_clips = [inter.load_sequence(s) for s in inter.sequence_ids()]
        core = Core4DSource(root / "core4d")
        core_clips = [core.load_sequence(s) for s in core.sequence_ids()]
        core_fig = motion_figures(core4d_rows(core_clips))
        core_sole = motion_figures(core4d_rows(core_clips, refloor=False))
        loaded = {"interhuman": loader_figures(inter_clips), "core4d": loader_figures(core_clips)}
        counts = texts_and_scenes(root, args.sequences)
    print(f"generator realism: {args.sequences} sequences per format, seed {args.seed}; real = "
          "InterHuman (InterGen global_mean/std)\n")
    print_joint_table(gen, core_fig, real)
    print_summary(gen, core_fig, sole, core_sole, real, loaded, counts, timing, args.sequences)
    return 0


if __name__ == "__main__":
    sys.exit(main())
