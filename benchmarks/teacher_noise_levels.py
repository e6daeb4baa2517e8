"""Where along τ is a trained teacher wrong, and does its deterministic sampler stay on the data? (issue 8)

For a teacher run and the val clips of a motion + storyboard folder (e.g. ``teacher_fit.py``'s
``--out``), prints

1. per diffusion time τ, with each clip's own storyboard and fixed noise: the ε-MSE of ε̂
   (whatever the run's ``diffusion.prediction``), the RMS error of ẑ_0 = (z_τ − √(1 − ᾱ) ε̂) / √ᾱ
   against the clip's encoding z_0, and the RMS of ẑ_0 (the data's is about 1: the latents are
   standardised);
2. per sampler given with ``--sample`` (``ddim:K`` or ``ddpm:1000``, CFG ω = ``--guidance-weight``),
   the same clips sampled with their own storyboards (``s2c sample``'s seeds, so ``ddpm:1000`` is
   ``teacher_fit.py``'s row (a) for the same run and ω): RMS, max |z| and temporal roughness (mean
   squared difference of consecutive latent steps) of the sample, its decoded MPJPE against the
   reference (world frame, mm), the mean decoded |Δ²p| (mm / frame²) and its ratio to the ground
   truth's, and the foot-skate ratio, next to the VQ-VAE reconstruction's; under each sample the
   same latent requantised onto the frozen quantiser's code lattice (``FrozenDecoder.quantize``,
   what latent diffusion does with VQ latents before decoding), and under the reconstruction the
   encoded clips plus white noise σ ε for each ``--sigmas`` (standardised units). If the decoder
   turned small latent errors into sliding feet, noise of the size the samples deviate by would
   reproduce their skate and requantising would remove part of it.

An ε-network must reproduce z_τ in ε̂ to within a few per cent near τ = 1, where ẑ_0 multiplies
ε̂'s error by up to 1 / √ᾱ_T ≈ 160; a v-network (``diffusion.prediction = "v"``) does not
(``models/diffusion.py`` VPConfig).

Usage: ``OMP_NUM_THREADS=1 python benchmarks/teacher_noise_levels.py --run RUN --motion MOTION
--storyboard SB [--clips 10] [--sample ddim:50 --sample ddpm:1000] [--guidance-weight 1.6] [--sigmas 0.1 0.3]``
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402
import torch  # noqa: E402

from sketch2colab.datasets.generated_shards import generated_clip_id  # noqa: E402
from sketch2colab.datasets.motion_shards import load_motion_folder  # noqa: E402
from sketch2colab.datasets.shard_folder import clip_seed  # noqa: E402
from sketch2colab.models.metrics.physics import foot_skate_ratio  # noqa: E402
from sketch2colab.pipelines.generators import load_generator  # noqa: E402
from sketch2colab.pipelines.sample_stage import sample_request  # noqa: E402
from sketch2colab.pipelines.training.stage_vqvae import mean_acceleration  # noqa: E402
from sketch2colab.storyboard.shards import load_storyboard_folder  # noqa: E402

TAUS = (0.02, 0.1, 0.3, 0.5, 0.7, 0.9, 1.0)


def decoded_row(name: str, motion: dict, truth: torch.Tensor, fps: torch.Tensor, z: torch.Tensor | None,
                gt_accel: float | None) -> tuple[str, float]:
    p = motion["positions"].double()  # (B, H, N, 22, 3), m
    accel = float(mean_acceleration(p).mean()) * 1000
    mpjpe = float((p - truth).norm(dim=-1).mean()) * 1000
    skate = float(foot_skate_ratio(p, fps).mean())
    zs = "" if z is None else (f"{float(z.pow(2).mean().sqrt()):>8.3f}{float(z.abs().max()):>8.2f}"
                               f"{float((z[:, 1:] - z[:, :-1]).pow(2).mean()):>8.3f}")
    ratio = "" if gt_accel is None else f"{accel / gt_accel:>8.2f}"
    return f"{name:24}{zs:>16}{mpjpe:>10.1f}{accel:>10.2f}{ratio:>8}{skate:>10.3f}", accel


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--run", required=True, help="teacher run folder")
    p.add_argument("--motion", required=True)
    p.add_argument("--storyboard", required=True)
    p.add_argument("--split", default="val")
    p.add_argument("--clips", type=int, default=10)
    p.add_argument("--sample", action="append", default=[], metavar="SAMPLER:STEPS",
                   help="e.g. ddim:50 or ddpm:1000 (repeatable; default ddim:50)")
    p.add_argument("--guidance-weight", type=float, default=1.6)
    p.add_argument("--sigmas", type=float, nargs="*", default=[0.1, 0.2, 0.3, 0.5],
                   help="white-noise levels added to the encoded clips (standardised units; none: no rows)")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args()
    torch.set_num_threads(int(os.environ["OMP_NUM_THREADS"]))
    gen = load_generator(args.run)
    if gen.kind != "teacher":
        raise SystemExit(f"{args.run} is a {gen.kind} run, not a teacher")
    dec, sched = gen.frozen.decoder, gen.model.schedule
    refs = {c.clip_id: c for c in load_motion_folder(args.motion, args.split)}
    boards = [sb for sb in load_storyboard_folder(args.storyboard, args.split) if sb.clip_id in refs][:args.clips]
    if not boards:
        raise SystemExit(f"no {args.split} storyboards with reference clips")
    jobs = [(sb, refs[sb.clip_id], 0) for sb in boards]
    seeds = [clip_seed(args.seed, generated_clip_id(sb.clip_id, 0)) for sb in boards]  # s2c sample's seeds
    request = sample_request(gen, jobs, seeds, "ddim", 1, args.guidance_weight)
    _, cond, mask = gen._prepare(request)
    with torch.no_grad():
        z0 = dec.encode(request.batch["features"].to(gen.device), mask)
    keep = mask[:, None, :, None].to(z0.dtype)
    count = keep.expand_as(z0).sum()
    rms = lambda x: float(((x ** 2 * keep).sum() / count).sqrt())  # noqa: E731
    print(f"{args.run}: diffusion.prediction = {sched.config.prediction!r}, {len(boards)} {args.split} clips")
    print(f"{'tau':>6}{'alpha_bar':>11}{'eps MSE':>10}{'z0_hat err':>12}{'z0_hat RMS':>12}")
    noise_gen = torch.Generator().manual_seed(args.seed)
    for tau_value in TAUS:
        tau = torch.full((z0.shape[0],), tau_value, device=z0.device)
        noise = torch.randn(z0.shape, generator=noise_gen).to(z0) * keep
        z_tau = sched.add_noise(z0, noise, tau).to(z0.dtype) * keep
        with torch.no_grad():
            eps = gen.model.eps(z_tau, tau, cond, mask) * keep
        z0_hat = sched.predict_z0(z_tau, eps, tau)
        print(f"{tau_value:>6.2f}{float(sched.alpha_bar(tau[:1])):>11.2e}{rms(eps - noise) ** 2:>10.4f}"
              f"{rms(z0_hat - z0):>12.3f}{rms(z0_hat):>12.3f}")

    truth = torch.as_tensor(np.stack([np.asarray(refs[sb.clip_id].positions) for sb in boards])).double()
    fps = torch.tensor([float(refs[sb.clip_id].fps) for sb in boards], dtype=torch.float64)
    print(f"\n{'':24}{'z RMS':>8}{'max|z|':>8}{'rough':>8}{'MPJPE mm':>10}{'|d2p| mm':>10}{'/ gt':>8}{'skate':>10}")
    gt_line, gt_accel = decoded_row("ground truth", {"positions": truth}, truth, fps, None, None)
    print(gt_line)
    with torch.no_grad():
        print(decoded_row("VQ-VAE reconstruction", gen._decoded(z0, mask), truth, fps, z0, gt_accel)[0])
        for sigma in args.sigmas:
            noisy = z0 + sigma * torch.randn(z0.shape, generator=noise_gen).to(z0) * keep
            print(decoded_row(f"  + {sigma:g} white noise", gen._decoded(noisy, mask), truth, fps, noisy, gt_accel)[0])
    for spec in args.sample or ["ddim:50"]:
        sampler, steps = spec.split(":")
        request = sample_request(gen, jobs, seeds, sampler, int(steps), args.guidance_weight)
        began = time.perf_counter()
        z, _ = gen.sample_latent(request)
        line = decoded_row(f"{spec} ({time.perf_counter() - began:.0f} s)", gen._decoded(z, mask), truth, fps,
                           z, gt_accel)[0]
        print(line, flush=True)
        snapped = dec.quantize(z, mask)
        print(decoded_row("  requantised", gen._decoded(snapped, mask), truth, fps, snapped, gt_accel)[0], flush=True)


if __name__ == "__main__":
    main()
