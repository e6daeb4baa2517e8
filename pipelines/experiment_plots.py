"""The plots of ``s2c experiment`` (Fig. 4 style, Supp. S4.5 "Diagnostics"), PNGs with matplotlib.

- ``error_curves.png``: per-clip error over the clip — the mean joint-position distance to the
  reference, metres, per frame — as the median over test clips (all seeds) with the IQR band.
- ``reliability.png``: the reliability diagram of the recorded contact probability
  π(contact) + π(hold) against the reference's contacts (10 equal-width bins), with ECE.
- ``contact_timing.png``: contact onsets of the generated clips against the reference's
  (seconds, generated − reference; the first frame a clip enters contact), and the share of
  clips in contact around the reference onset with its contact window shaded gray.
- ``energy_trace.png``: energy vs solver step of the guided student — the raw energy
  Σ λ_r(t) E_r of S50–S52 and the latent energy E_lat (S35) at each Heun step's state, median
  over the traced clips (all seeds) with the IQR band, against the same student unguided
  (η_raw = η_lat = 0); from the student rows' ``energy_trace.json`` (:mod:`.energy_trace`).

Each function returns the Markdown lines for ``report.md`` (an image, or why it is absent).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Sequence

import numpy as np
import torch

from sketch2colab.datasets.generated_shards import load_generation_records
from sketch2colab.datasets.motion import MotionClip
from sketch2colab.datasets.motion_shards import load_motion_folder
from sketch2colab.models import metrics as M
from sketch2colab.pipelines.evaluation.evaluate_stage import contact_frames, contact_probability_frames
from sketch2colab.pipelines.energy_trace import median_and_band
from sketch2colab.pipelines.experiment_stage import STUDENT, TRACE_FILE, Row
from sketch2colab.pipelines.training.ctmc_data import object_boxes

BINS = 10
WINDOW_S = 2.0  # contact-timing curves span the reference onset ± this, seconds


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _by_row(rows: Sequence[Row]) -> dict[str, list[Row]]:
    out: dict[str, list[Row]] = {}
    for row in rows:
        if (row.generated / "meta" / "info.json").is_file():
            out.setdefault(row.name, []).append(row)
    return out


def _pairs(rows: Sequence[Row], refs: dict[str, MotionClip], split: str):
    """(generated clip, its reference, its recorded occupancy) of every seed's folder of one row."""
    for row in rows:
        records = {r.clip_id: r for r in load_generation_records(row.generated, split)}
        for clip in load_motion_folder(row.generated, split):
            rec = records[clip.clip_id]
            yield clip, refs[rec.reference_clip_id], rec.phase_occupancy


def frame_errors(clip: MotionClip, reference: MotionClip) -> np.ndarray:
    """(N,) mean distance over humans and joints between a clip and its reference, metres."""
    diff = np.asarray(clip.positions, np.float64) - np.asarray(reference.positions, np.float64)  # (H, N, 22, 3)
    return np.linalg.norm(diff, axis=-1).mean(axis=(0, 2))


def plot_error_curves(groups: dict[str, list[Row]], refs: dict, split: str, path: Path) -> list[str]:
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6, 3.5))
    for name, rows in groups.items():
        pairs = list(_pairs(rows, refs, split))
        errors = np.stack([frame_errors(c, r) for c, r, _ in pairs])  # (clips, N)
        t = np.arange(errors.shape[1]) / pairs[0][0].fps
        q25, q50, q75 = np.percentile(errors, [25, 50, 75], axis=0)
        ax.plot(t, q50, label=name)
        ax.fill_between(t, q25, q75, alpha=0.25)
    medians = np.concatenate([line.get_ydata() for line in ax.get_lines()])
    if medians.min() > 0 and medians.max() / medians.min() > 10:  # one far-off row would flatten the others
        ax.set_yscale("log")
    ax.set(xlabel="time in clip (s)", ylabel="joint position error (m)", title="Per-clip error: median, IQR")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return [f"![per-clip error curves]({path.name}) — per-frame mean joint distance to the reference over "
            f"test clips: median (line) and interquartile range (band)."]


def _calibration_data(rows: Sequence[Row], refs: dict, split: str, boxes: dict) -> tuple[np.ndarray, np.ndarray]:
    probs, truths = [], []
    for clip, ref, occ in _pairs(rows, refs, split):
        if occ.ndim == 2 and occ.shape[-1] >= 2:
            probs.append(contact_probability_frames(occ, clip.num_frames).numpy())
            truths.append(contact_frames(ref, boxes))
    if not probs:
        return np.zeros(0), np.zeros(0, bool)
    return np.concatenate(probs), np.concatenate(truths)


def plot_reliability(groups: dict[str, list[Row]], refs: dict, split: str, boxes: dict, path: Path) -> list[str]:
    data = {name: _calibration_data(rows, refs, split, boxes) for name, rows in groups.items()}
    data = {name: d for name, d in data.items() if len(d[0])}
    if not data:
        return ["Reliability diagram: not drawn — no generated folder recorded a CTMC occupancy with S >= 2 "
                "(the student sampled without phase scheduling), so there is no contact probability to calibrate."]
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(4, 4))
    for name, (prob, truth) in data.items():
        prob_t, truth_t = torch.from_numpy(prob)[None], torch.from_numpy(truth)[None]
        bins = M.reliability_bins(prob_t, truth_t, num_bins=BINS)  # the bins the printed ECE is computed on
        used = bins.count > 0
        ece = 100.0 * M.expected_calibration_error(prob_t, truth_t, num_bins=BINS)
        ax.plot(bins.confidence[used].numpy(), bins.frequency[used].numpy(), "o-", label=f"{name} (ECE {ece:.1f} %)")
    ax.plot([0, 1], [0, 1], "k--", lw=0.8)
    ax.set(xlabel="predicted contact probability", ylabel="observed contact frequency", title="Reliability")
    ax.legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return [f"![reliability diagram]({path.name}) — contact probability π(contact) + π(hold) against the "
            f"reference's contacts, {BINS} bins."]


def _onset(contact: np.ndarray) -> int | None:
    """First frame entering contact after a frame out of contact (None: no such frame)."""
    starts = np.flatnonzero(contact[1:] & ~contact[:-1]) + 1
    return int(starts[0]) if len(starts) else None


def plot_contact_timing(groups: dict[str, list[Row]], refs: dict, split: str, boxes: dict,
                        path: Path) -> list[str]:
    offsets: dict[str, list[float]] = {}
    curves: dict[str, list[np.ndarray]] = {}
    for name, rows in groups.items():
        for clip, ref, _ in _pairs(rows, refs, split):
            truth, made = contact_frames(ref, boxes), contact_frames(clip, boxes)
            start, half = _onset(truth), int(round(WINDOW_S * clip.fps))
            if start is None:
                continue
            got = _onset(made)
            if got is not None:
                offsets.setdefault(name, []).append((got - start) / clip.fps)
            for key, contact in ((name, made), ("reference", truth)):
                window = np.full(2 * half + 1, np.nan)
                lo, hi = max(0, start - half), min(len(contact), start + half + 1)
                window[lo - start + half:hi - start + half] = contact[lo:hi]
                curves.setdefault(key, []).append(window)
    if not curves:
        return ["Contact-transition timing: not drawn — no reference test clip enters contact."]
    plt = _pyplot()
    fig, (left, right) = plt.subplots(1, 2, figsize=(8, 3.2))
    for name, windows in curves.items():
        share = np.nanmean(np.stack(windows), axis=0)
        right.plot(np.linspace(-WINDOW_S, WINDOW_S, len(share)), share, label=name,
                   **({"color": "k", "ls": "--"} if name == "reference" else {}))
    right.axvspan(0, WINDOW_S, color="0.85", zorder=0)
    right.set(xlabel="time from the reference's contact onset (s)", ylabel="share of clips in contact")
    right.legend(fontsize=6)
    names = list(offsets)
    if names:
        left.boxplot([offsets[n] for n in names], orientation="horizontal")
        left.set_yticks(range(1, len(names) + 1), [n[:28] for n in names], fontsize=6)
    left.axvline(0, color="k", lw=0.8)
    left.set(xlabel="onset offset, generated − reference (s)")
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)
    summary = "; ".join(f"{n}: median |offset| {np.median(np.abs(v)):.2f} s over {len(v)} clips"
                        for n, v in offsets.items())
    return [f"![contact-transition timing]({path.name}) — left: contact-onset offsets; right: share of clips in "
            f"contact around the reference onset (gray: after it). {summary or 'no generated clip entered contact.'}"]


def _traces(rows: Sequence[Row]) -> dict[str, dict[str, list]]:
    """{guided|unguided: {"t": (Q,), "raw": (Q, clips), "latent": (Q, clips)}} over every seed's trace."""
    out: dict[str, dict[str, list]] = {}
    for row in rows:
        path = row.evaluation / TRACE_FILE
        if not path.is_file():
            continue
        for name, trace in json.loads(path.read_text()).items():
            entry = out.setdefault(name, {"t": trace["t"], "raw": [], "latent": []})
            if trace["t"] != entry["t"]:
                continue  # another step count: not averaged with the first seed's
            for key in ("raw", "latent"):
                if trace[key]:
                    entry[key].append(np.asarray(trace[key]))
    return {name: {"t": e["t"], **{k: np.concatenate(e[k], axis=1) if e[k] else None for k in ("raw", "latent")}}
            for name, e in out.items()}


def plot_energy_trace(rows: Sequence[Row], path: Path) -> list[str]:
    """Energy vs solver step of the guided student against the same student unguided (module docstring)."""
    traces = _traces(rows)
    if "guided" not in traces:
        return ["Energy vs solver step: no student energy trace (`--trace-clips 0`, or no student row)."]
    plt = _pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    summary = []
    labels = ("raw energy Σ λ_r(t) E_r (S50–S52)", "latent energy E_lat (S35)")
    for ax, key, label in zip(axes, ("raw", "latent"), labels):
        for name, style in (("guided", "-"), ("unguided", "--")):
            trace = traces.get(name)
            if trace is None or trace[key] is None:
                continue
            t = np.asarray(trace["t"])
            mid, lo, hi = median_and_band(trace[key])
            ax.plot(t, mid, style, label=f"{name} (median)")
            ax.fill_between(t, lo, hi, alpha=0.2)
            summary.append(f"{label.split(' (')[0]} at t = {t[-1]:.3g}, {name}: {mid[-1]:.4g}")
        ax.set_xlim(1.0, 0.0)  # sampling runs t from 1 (noise) down to 0 (data)
        ax.set_xlabel("flow time t of the solver step (1 = noise → 0 = data)")
        ax.set_title(label, fontsize=9)
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    clips = traces["guided"]["raw"].shape[1] if traces["guided"]["raw"] is not None else 0
    return [f"![energy vs solver step]({path.name}) — the guided student against itself unguided "
            f"(η_raw = η_lat = 0), median and IQR over {clips} traced clips; " + "; ".join(summary) + "."]


def write_plots(rows: Sequence[Row], motion_dir: Path, split: str, out_dir: Path) -> list[str]:
    """All plots into ``out_dir`` (the report's folder); returns the report's Markdown lines."""
    groups = _by_row([r for r in rows if r.key != "vqvae-reconstruction"])
    if not groups:
        return ["No generated folder to plot."]
    refs = {c.clip_id: c for c in load_motion_folder(motion_dir, split)}
    boxes = object_boxes(motion_dir)
    plots = Path(out_dir) / "plots"
    plots.mkdir(parents=True, exist_ok=True)
    lines = plot_error_curves(groups, refs, split, plots / "error_curves.png")
    lines += plot_reliability(groups, refs, split, boxes, plots / "reliability.png")
    lines += plot_contact_timing(groups, refs, split, boxes, plots / "contact_timing.png")
    lines += plot_energy_trace([r for r in rows if r.key == STUDENT], plots / "energy_trace.png")
    return [line.replace("](", "](plots/", 1) if line.startswith("![") else line for line in lines]
