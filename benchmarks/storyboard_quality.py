"""Storyboard quality: do the synthesized storyboards read like an animator's? (issue 13; Supp. S4.1)

Builds its own input with the CLI — ``s2c synth`` then ``s2c ingest --clip-frames 120
--stride 60`` for both formats (CORE4D-format at 15 fps, InterHuman-format at 30 fps) — and
synthesizes storyboards twice in the same run: with this checkout (``after``) and with the
code of ``--baseline-rev`` (``before``; default the commit issue 13 started from), extracted
with ``git archive`` into a temporary folder and run as ``s2c storyboard`` from there. Both
are measured the same way (:mod:`sketch2colab.storyboard.quality`), against reference events
detected on the motion by this checkout's ``events.detect_events``:

- K histogram (goal: every K in 2..5 on some clips);
- share of keyframes on contact events (onset, offset, hand-off, ±2 frames), on gait-only
  speed peaks (±1 frame of a peak of a travelling person's mean 22-joint speed — the signal
  the old detector used — with no contact or travel event within ±2 frames), and on no
  event at all (coverage fillers);
- contact onsets / offsets with a keyframe within ±2 frames (goal >= 90%);
- the largest keyframe-free run of frames (goal <= N/2) and the first keyframe's frame;
- per-vertex stroke offset (drawn − clean, jitter and Perlin together) and its ratio to the
  local clean segment spacing (goal: never above 1), clean segment lengths, the
  low-frequency part of the offset (mean over 5 consecutive vertices);
- keypose dislocation (largest per figure) as % of the figure's height (goal 1–2%);
- figure height (vertical extent of a keypose) as % of the canvas;
- arrows on a drawn stroke (tail and head within 0.5 px of one stroke) and over a break;
- 2D/3D mismatch |Π_cam(points_3d) − clean| (goal <= 0.5 px).

It also writes storyboard strips of the same clips before and after, named
``<out>/strips/<format>-<n>-<what>-{before,after}.png``.

Usage: ``python benchmarks/storyboard_quality.py [--out runs/storyboard_quality]
[--sequences-core4d 210] [--sequences-interhuman 75] [--baseline-rev REV|none]``
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS"):
    os.environ[_var] = "1"  # before numpy is imported (and inherited by the subprocesses)
os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

import argparse  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import pyarrow as pa  # noqa: E402
from scipy.signal import find_peaks  # noqa: E402

from sketch2colab.datasets.motion import MotionClip  # noqa: E402
from sketch2colab.datasets.motion_shards import load_motion_folder  # noqa: E402
from sketch2colab.datasets.shard_folder import list_shards, read_parquet, tensor_type  # noqa: E402
from sketch2colab.storyboard import quality  # noqa: E402
from sketch2colab.storyboard.events import EventConfig, detect_events, root_motion  # noqa: E402
from sketch2colab.storyboard.perturb import figure_heights  # noqa: E402
from sketch2colab.storyboard.render import render_strip, write_png  # noqa: E402
from sketch2colab.storyboard.shards import storyboards_from_table  # noqa: E402
from sketch2colab.storyboard.synthesize import _object_rotations  # noqa: E402
from sketch2colab.storyboard.trajectories import savgol_smooth  # noqa: E402
from sketch2colab.storyboard.types import Storyboard  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
BASELINE_REV = "2d84368"  # main when issue 13 started
CODE_FOLDERS = ("datasets", "storyboard", "models", "pipelines", "configs")
FORMATS = ("core4d", "interhuman")
CONTACT = ("contact_onset", "contact_offset", "handoff")
BEATS = CONTACT + ("root_start", "root_stop", "root_reversal", "root_turn")


def cli(args: list[str], pythonpath: Path | None = None) -> None:
    """Run ``s2c ARGS`` (this checkout's, or the one importable from ``pythonpath``)."""
    env = dict(os.environ)
    if pythonpath is not None:
        env["PYTHONPATH"] = str(pythonpath)
    print("   $ s2c " + " ".join(args), flush=True)
    subprocess.run([sys.executable, "-m", "sketch2colab.pipelines.cli", *args], check=True, env=env,
                   stdout=subprocess.DEVNULL)


def build_motion(root: Path, sequences: dict[str, int], seed: int) -> dict[str, Path]:
    """``s2c synth`` + ``s2c ingest`` (120-frame clips, stride 60) per format."""
    out = {}
    for fmt in FORMATS:
        cli(["synth", "--out", str(root / "raw"), "--clips", str(sequences[fmt]), "--seed", str(seed),
             "--format", fmt])
        out[fmt] = root / "motion" / fmt
        cli(["ingest", "--source", fmt, "--root", str(root / "raw" / fmt), "--out", str(out[fmt]),
             "--clip-frames", "120", "--stride", "60"])
    return out


def baseline_code(rev: str, root: Path) -> Path | None:
    """Extract ``rev``'s code folders; return a PYTHONPATH under which ``sketch2colab`` is it
    (a namespace package: a folder of links to the extracted folders comes first on the path)."""
    tree, shim = root / "tree", root / "shim" / "sketch2colab"
    tree.mkdir(parents=True)
    shim.mkdir(parents=True)
    archive = subprocess.run(["git", "-C", str(REPO), "archive", rev, *CODE_FOLDERS],
                             capture_output=True)
    if archive.returncode != 0:
        print(f"   baseline {rev!r} unavailable: {archive.stderr.decode().strip()}")
        return None
    subprocess.run(["tar", "-x", "-C", str(tree)], input=archive.stdout, check=True)
    for folder in CODE_FOLDERS:
        (shim / folder).symlink_to(tree / folder, target_is_directory=True)
    return shim.parent


def read_boards(folder: Path) -> dict[str, Storyboard]:
    """Every storyboard of a folder by clip id, shards read directly, so a baseline folder of
    format 1.0 reads too: its missing ``stroke_sources`` column is added as unknown (-1) and
    its integer ``traj_clean_frames`` read as floats."""
    boards = {}
    for shard in list_shards(folder):
        table = read_parquet(shard)
        if "stroke_sources" not in table.column_names:
            lengths = table.column("stroke_lengths").to_pylist()
            table = table.append_column("stroke_sources", pa.array(
                [[-1] * int(sum(row)) for row in lengths], tensor_type(pa.int32())))
        boards.update({b.clip_id: b for b in storyboards_from_table(table, str(shard))})
    return boards


def reference_events(clip: MotionClip, meshes: dict) -> tuple:
    """This checkout's events of a clip (the same reference for before and after)."""
    boxes = np.array([[meshes[n].vertices.min(0), meshes[n].vertices.max(0)]
                      for n in clip.object_names]).reshape(-1, 2, 3)
    return detect_events(clip.positions, clip.fps, EventConfig(), _object_rotations(clip.object_poses),
                         clip.object_poses[..., :3], clip.object_anchors, boxes)


def gait_peaks(clip: MotionClip) -> np.ndarray:
    """Frames of peaks of a travelling person's smoothed mean 22-joint speed (gait steps)."""
    vel = np.gradient(clip.positions, 1.0 / clip.fps, axis=1)
    speed = savgol_smooth(np.linalg.norm(vel, axis=-1).mean(-1), max(3, round(0.25 * clip.fps)) | 1,
                          2, axis=1)                                               # (H, N)
    _, travelling = root_motion(clip.positions, clip.fps, EventConfig())
    frames = [p for h in range(len(speed)) for p in find_peaks(speed[h], prominence=0.1)[0]
              if travelling[h, p]]
    return np.asarray(sorted(set(frames)), np.int64)


def measure(boards: dict[str, Storyboard], clips: dict[str, MotionClip], events: dict[str, tuple],
            gait: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Pooled per-item measurements of one folder (every array over all its clips)."""
    m: dict[str, list] = {k: [] for k in (
        "k", "on_contact", "on_gait", "filler", "onset", "offset", "longest", "first", "offset_px",
        "ratio", "segment", "wobble", "dislocation", "height", "on_stroke", "over_break",
        "mismatch", "per_human")}
    for cid, sb in boards.items():
        keys, n = np.asarray(sb.keyframe_frames), sb.num_frames
        frame = lambda kinds: np.array([e.frame for e in events[cid] if e.kind in kinds], np.int64)
        m["k"].append([sb.num_keyframes])
        m["on_contact"].append(quality.covered(keys, frame(CONTACT)))
        near_beat = quality.covered(keys, frame(BEATS))
        m["on_gait"].append(quality.covered(keys, gait[cid], 1) & ~near_beat)
        m["filler"].append(~quality.covered(keys, frame(BEATS + ("speed_peak",))))
        m["onset"].append(quality.covered(frame(("contact_onset",)), keys))
        m["offset"].append(quality.covered(frame(("contact_offset",)), keys))
        runs = quality.keyframe_free_runs(keys, n)
        m["longest"].append([runs.max() / n])
        m["first"].append([keys.min()])
        for traj in sb.trajectories:
            moved, spacing = quality.stroke_offsets(traj)
            m["offset_px"].append(moved)
            m["ratio"].append(moved / np.maximum(spacing, 1e-9))
            m["segment"].append(np.linalg.norm(np.diff(traj.clean, axis=0), axis=-1))
            m["mismatch"].append(quality.projection_mismatch(traj, sb.camera))
            placed = quality.arrow_placement(traj)
            if placed is not None:
                m["on_stroke"].append([placed[0]])
                m["over_break"].append([placed[1]])
            for stroke, index in zip(traj.strokes, quality.stroke_sources(traj)):
                if len(stroke) >= 5:
                    shift = np.asarray(stroke, float) - np.asarray(traj.clean, float)[index]
                    kernel = np.ones(5) / 5
                    low = np.stack([np.convolve(shift[:, c], kernel, "valid") for c in (0, 1)], -1)
                    m["wobble"].append(np.linalg.norm(low, axis=-1))
        heights = figure_heights(sb.keyposes_2d_clean)
        m["dislocation"].append(quality.dislocation_fractions(sb.keyposes_2d, sb.keyposes_2d_clean,
                                                              heights).ravel())
        m["height"].append((heights / sb.camera.height).ravel())
        m["per_human"].append([len(sb.trajectories) / max(sb.keyposes_2d.shape[1], 1)])
    return {k: np.concatenate([np.ravel(np.asarray(v, float)) for v in vals]) if vals else np.zeros(0)
            for k, vals in m.items()}


def _pct(x: np.ndarray) -> str:
    return f"{100 * x.mean():.1f}% ({int(x.sum())}/{len(x)})" if len(x) else "n/a"


def _stats(x: np.ndarray, unit: str = "", scale: float = 1.0) -> str:
    if not len(x):
        return "n/a"
    x = x * scale
    return (f"mean {x.mean():.2f} p5 {np.percentile(x, 5):.2f} median {np.median(x):.2f} "
            f"p95 {np.percentile(x, 95):.2f} max {x.max():.2f}{unit}")


def rows(m: dict[str, np.ndarray], num_frames: int) -> list[tuple[str, str, str]]:
    """(figure, goal, value) rows of one folder's measurements."""
    k = m["k"].astype(int)
    hist = " ".join(f"K={v}:{int((k == v).sum())}" for v in range(1, 7) if (k == v).any())
    every = all((k == v).any() for v in range(2, 6))
    worst = m["longest"].max() if len(m["longest"]) else np.nan
    return [
        ("clips", ">= 200", f"{len(k)} {'MET' if len(k) >= 200 else 'NOT MET'}"),
        ("K histogram", "every K in 2..5", f"{hist} {'MET' if every else 'NOT MET'}"),
        ("keyframes on contact events (+-2)", "", _pct(m["on_contact"])),
        ("keyframes on gait-only speed peaks", "low", _pct(m["on_gait"])),
        ("keyframes on no event (fillers)", "", _pct(m["filler"])),
        ("contact onsets covered (+-2)", ">= 90%", _pct(m["onset"])),
        ("contact offsets covered (+-2)", ">= 90%", _pct(m["offset"])),
        ("largest keyframe-free run / N", "<= 0.5",
         f"{_stats(m['longest'])}; clips over 0.5: {int((m['longest'] > 0.5).sum())} "
         f"{'MET' if worst <= 0.5 else 'NOT MET'}"),
        ("first keyframe, frame", "early", _stats(m["first"])),
        ("stroke vertex offset, px", "", _stats(m["offset_px"])),
        ("offset / local segment spacing", "never > 1",
         f"{_stats(m['ratio'])}; over 1: {int((m['ratio'] > 1).sum())} "
         f"{'MET' if len(m['ratio']) and m['ratio'].max() <= 1 else 'NOT MET'}"),
        ("clean segment length, px", "", _stats(m["segment"])),
        ("low-frequency offset (5-vertex mean), px", "visible", _stats(m["wobble"])),
        ("dislocation, % of figure height", "1-2%", _stats(m["dislocation"], "%", 100.0)),
        ("figure height, % of canvas", "readable", _stats(m["height"], "%", 100.0)),
        ("arrows on a drawn stroke", "100%", _pct(m["on_stroke"])),
        ("arrows over a break", "0%", _pct(m["over_break"])),
        ("2D/3D mismatch, px", "<= 0.5",
         f"{_stats(m['mismatch'])} {'MET' if len(m['mismatch']) and m['mismatch'].max() <= 0.5 else 'NOT MET'}"),
        ("trajectories per human", "", _stats(m["per_human"])),
    ]


def pick_clips(clips: dict[str, MotionClip], events: dict[str, tuple], count: int = 3) -> list[tuple[str, str]]:
    """(clip id, why) of the clips whose strips are written: the first with a contact offset,
    the first with a root reversal, the first with a hand-off (else the next clip)."""
    ids = sorted(clips)
    chosen: list[tuple[str, str]] = []
    for kind in ("contact_offset", "root_reversal", "handoff"):
        for cid in ids:
            if any(e.kind == kind for e in events[cid]) and cid not in [c for c, _ in chosen]:
                chosen.append((cid, kind))
                break
    for cid in ids:
        if len(chosen) >= count:
            break
        if cid not in [c for c, _ in chosen]:
            chosen.append((cid, "first"))
    return chosen[:count]


def write_strips(out: Path, fmt: str, picks: list[tuple[str, str]],
                 folders: dict[str, dict[str, Storyboard]]) -> list[Path]:
    written = []
    for n, (cid, why) in enumerate(picks):
        for when, boards in folders.items():
            if cid in boards:
                path = out / "strips" / f"{fmt}-{n}-{why}-{when}.png"
                write_png(path, render_strip(boards[cid]))
                written.append(path)
    return written


def print_table(fmt: str, fps: float, results: dict[str, list[tuple[str, str, str]]]) -> None:
    print(f"\n{fmt} ({fps:g} fps, 120-frame clips)")
    names = list(results)
    first = results[names[0]]
    for i, (figure, goal, _) in enumerate(first):
        print(f"  {figure} [goal: {goal or '-'}]")
        for name in names:
            print(f"      {name:<7}{results[name][i][2]}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", type=Path, default=REPO / "runs" / "storyboard_quality",
                        help="where the strips (and, with --keep, the folders) go")
    parser.add_argument("--sequences-core4d", type=int, default=210,
                        help="generated CORE4D-format sequences (one 120-frame clip each)")
    parser.add_argument("--sequences-interhuman", type=int, default=75,
                        help="generated InterHuman-format sequences (about 3 clips each)")
    parser.add_argument("--baseline-rev", default=BASELINE_REV,
                        help="git revision whose storyboard code is the baseline ('none': skip)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--keep", action="store_true", help="keep the motion and storyboard folders")
    args = parser.parse_args()

    with tempfile.TemporaryDirectory(prefix="s2c-quality-") as tmp:
        work = args.out / "folders" if args.keep else Path(tmp)
        print("input (this checkout):")
        motion = build_motion(work, {"core4d": args.sequences_core4d,
                                     "interhuman": args.sequences_interhuman}, args.seed)
        shim = None
        if args.baseline_rev != "none":
            print(f"baseline: the storyboard stage of {args.baseline_rev}")
            shim = baseline_code(args.baseline_rev, Path(tmp) / "baseline")
        for fmt in FORMATS:
            if shim is not None:
                cli(["storyboard", "--motion", str(motion[fmt]), "--out", str(work / "before" / fmt)], shim)
            print("after: this checkout")
            cli(["storyboard", "--motion", str(motion[fmt]), "--out", str(work / "after" / fmt)])
        from sketch2colab.pipelines.storyboard_stage import _objects
        for fmt in FORMATS:
            clips = {c.clip_id: c for c in load_motion_folder(motion[fmt])}
            meshes = _objects(motion[fmt])[0]
            events = {cid: reference_events(c, meshes) for cid, c in clips.items()}
            gait = {cid: gait_peaks(c) for cid, c in clips.items()}
            folders = {when: read_boards(work / when / fmt) for when in ("before", "after")
                       if (work / when / fmt).is_dir()}
            results = {when: rows(measure(boards, clips, events, gait), 120)
                       for when, boards in folders.items()}
            print_table(fmt, next(iter(clips.values())).fps, results)
            strips = write_strips(args.out, fmt, pick_clips(clips, events), folders)
            print("  strips: " + " ".join(str(p) for p in strips))


if __name__ == "__main__":
    main()
