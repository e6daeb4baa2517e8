"""Where a trained VQ-VAE's reconstruction error sits: root vs body, quantiser vs the rest (issue 16).

Loads a ``s2c train vqvae`` run (EMA weights) and, on whole clips of the val and train splits of
a motion folder (the first ``--clips`` of each), prints the MPJPE (mm) of the decode split into
the root (pelvis) error and the pelvis-relative joint error, for the quantised decode D(Q(E(x)))
that later stages use and for the continuous decode D(E(x)) that skips the residual quantiser.
Train ≈ val says the error is not over-fitting; quantised − continuous is what the quantiser
costs. ``benchmarks/vqvae_recon.py --out DIR`` leaves its runs (``DIR/run-*``) and data
(``DIR/motion-*``) for this script.

Usage: ``python benchmarks/vqvae_error_split.py --run RUN --motion MOTION [--clips 16]``
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch

from sketch2colab.models.decoder_api import FrozenDecoder
from sketch2colab.models.features import unpack_motion
from sketch2colab.pipelines.training.experiment import load_experiment
from sketch2colab.pipelines.training.data import collate_batch
from sketch2colab.pipelines.training.stage_vqvae import VQVAEStage

CONFIG = Path(__file__).resolve().parents[1] / "configs" / "tiny.toml"


def split_errors(decoded: torch.Tensor, truth: torch.Tensor, human_mask: torch.Tensor) -> dict[str, float]:
    """MPJPE, root and pelvis-relative error (mm) over present humans; positions (B, H, N, 22, 3)."""
    mask = human_mask.float()

    def mean_mm(err: torch.Tensor) -> float:  # (B, H, N, J) -> mm over present humans
        return 1000.0 * float((err.mean(dim=(2, 3)) * mask).sum() / mask.sum())

    rel = (decoded - decoded[..., :1, :]) - (truth - truth[..., :1, :])
    return {"mpjpe": mean_mm((decoded - truth).norm(dim=-1)),
            "root": mean_mm((decoded[..., :1, :] - truth[..., :1, :]).norm(dim=-1)),
            "relative": mean_mm(rel.norm(dim=-1))}


@torch.no_grad()
def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--run", required=True, help="a `s2c train vqvae` run or checkpoint folder")
    p.add_argument("--motion", required=True, help="the motion folder it was trained on")
    p.add_argument("--clips", type=int, default=16, help="clips per split (default 16)")
    args = p.parse_args()
    torch.set_num_threads(1)
    dec = FrozenDecoder.load(args.run)
    c = dec.config
    config = load_experiment(CONFIG, [f"data.motion_dir={args.motion}"])
    stage = VQVAEStage(config.data, config.vqvae)
    stage.stats = dec.stats  # normalise with the run's own feature statistics
    print(f"{args.run}: codebooks {list(c.codebook_sizes)}, width {c.width}, d {c.latent_dim}")
    print(f"{'split':6} {'clips':>5} {'decode':>11} {'MPJPE mm':>9} {'root mm':>8} {'relative mm':>12}")
    for split in ("val", "train"):
        ds = stage.dataset(split, whole_clips=True)
        batch = collate_batch([ds[i] for i in range(min(len(ds), args.clips))], c.max_humans, c.max_objects)
        feats, mask = batch["features"], batch["entity_mask"]
        latent = dec.model.encode_continuous(feats, mask)
        for name, z in (("quantised", dec.model.quantize(latent, mask)["z"]), ("continuous", latent)):
            motion = unpack_motion(dec.model.decode(z, mask).float(), dec.mean, dec.std, c.max_humans)
            e = split_errors(motion["positions"], batch["positions"], mask[:, :c.max_humans])
            print(f"{split:6} {len(feats):>5} {name:>11} {e['mpjpe']:>9.1f} {e['root']:>8.1f} {e['relative']:>12.1f}")


if __name__ == "__main__":
    main()
