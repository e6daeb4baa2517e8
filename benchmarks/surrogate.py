"""Benchmark: the Jacobian surrogate B_ρ against the exact VJP where the sampler uses it (issue 9 §3;
Supp. S2.5.6, S3, Eqs. S36, S47, S48, S50–S52).

Goal: B_ρ ∇_M E at least 5× faster than the exact vector–Jacobian product (∂D/∂z)ᵀ ∇_M E, at a
cosine similarity >= 0.9 between the two, on the real guidance energies.

What it does, in one run:

1. Runs: one or more ``s2c train surrogate`` runs (``--surrogate``, e.g. the static S3 operator
   and the z-dependent variant), all trained against the same VQ-VAE; with ``--out`` instead,
   everything is built and trained there first (``s2c synth`` -> ``ingest`` 120-frame clips ->
   ``storyboard`` -> ``train vqvae`` -> ``train align`` -> ``train surrogate`` once per
   ``--conditioning``, each within its minutes; ``benchmarks/teacher_fit.py``'s helpers).
2. Energies: the val clips of the runs' motion folder (2 humans, 1 object, N frames), each with
   its own storyboard from the runs' storyboard folder, and the sampler's own raw energy
   (``pipelines/student_guidance.py``: ``storyboard_targets`` -> ``raw_energy_fn``, i.e.
   Σ_r λ_r(t) E_r of ``models.energies`` with the time weights S50–S52 and the S45 gate at
   Algorithm S1's uniform π^(Q)), on the storyboards' stored 3D proxies (the sampler swaps in
   the aligner's lifts; which targets the energies pull towards does not change the operator
   being measured).
3. States along sampling paths: z_t = (1 − t) z_0 + t z_1 (Eq. S4), z_0 the frozen VQ-VAE's
   encoding of each val clip, z_1 ~ N(0, I) (seeded), at every ``--ts`` value. At each state:
   M = D(z_t), ∇_M E by autograd, then the exact ∇_z E(D(z)) = (∂D/∂z)ᵀ ∇_M E and each B_ρ ∇_M E.
   Printed per t and overall: the mean / min cosine over clips, the mean norm ratio
   ‖B_ρ ∇_M E‖ / ‖∇_z E‖, and the cosine on random probes u ~ N(0, I) (what L_B trains on) for
   comparison; plus two reference operators: the exact Jacobian of the clean clip (∂D/∂z at
   z_0) applied at z_t (how far the Jacobian moves along the path), and the exact product
   without the decoder's cross-slot terms (the ceiling of any operator that, like B_ρ, keeps
   entity slots apart).
4. Timing, batched over all val clips (median of ``--repeats`` after a warm-up, one thread by
   default): the Jacobian product alone (autograd VJP through the retained decoder graph vs
   B_ρ), and the whole u_raw of one sampler step (decode with / without a graph, energies,
   ∇_M E, then VJP / B_ρ). ``--paper-timing`` adds the VJP of a randomly initialised decoder of
   ``configs/paper.toml``'s size against a B_ρ of the paper's shape, on the same cotangents
   (time does not depend on the weights).

Threads: ``--threads`` (default 1) for torch and BLAS; on a busy machine more threads are slower.

Usage::

    python benchmarks/surrogate.py --surrogate RUN [--surrogate RUN2] [--ts 0.1,0.3,0.5,0.7,0.9]
        [--clips 32] [--repeats 5] [--threads 1] [--paper-timing]
    python benchmarks/surrogate.py --out WORK [--sequences 240] [--vqvae-minutes 12] [--minutes 15]
        [--conditioning static --conditioning latent]
"""

from __future__ import annotations

import os
import sys

_THREADS = next((a.split("=", 1)[1] for a in sys.argv if a.startswith("--threads=")), None)
if _THREADS is None and "--threads" in sys.argv:
    _THREADS = sys.argv[sys.argv.index("--threads") + 1]
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = _THREADS or "1"  # before numpy / torch: oversubscribed threads stall on busy cores

import argparse  # noqa: E402
import statistics  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Callable  # noqa: E402

import torch  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from teacher_fit import build_data, train_within  # noqa: E402

from sketch2colab.datasets.motion_shards import load_motion_folder, load_motion_objects  # noqa: E402
from sketch2colab.models.decoder_api import FrozenDecoder  # noqa: E402
from sketch2colab.models.sampler import GuidanceConfig, exact_jacobian_transpose  # noqa: E402
from sketch2colab.models.surrogate import HUMAN_KEYS, batch_cosine, motion_probes  # noqa: E402
from sketch2colab.pipelines.student_guidance import raw_energy_fn, storyboard_targets  # noqa: E402
from sketch2colab.pipelines.training.stage_surrogate import FrozenSurrogate, rf_states  # noqa: E402
from sketch2colab.storyboard.shards import load_storyboard_folder  # noqa: E402

KEYS = ("positions", "rotations_6d", "object_poses", "object_anchors")
TARGET_SPEEDUP, TARGET_COSINE = 5.0, 0.9


def load_clips(motion_dir: str, frames: int, count: int) -> tuple[list, dict]:
    """Val clips of ``frames`` frames with 2 humans and 1 object (the energies benchmark's inputs)."""
    clips = [c for c in load_motion_folder(motion_dir, "val")
             if c.num_frames == frames and c.num_humans == 2 and c.num_objects == 1][:count]
    if len(clips) < 2:
        raise SystemExit(f"{motion_dir}: only {len(clips)} val clips of {frames} frames with 2 humans and 1 "
                         f"object; build more data (--sequences)")
    return clips, load_motion_objects(motion_dir)


def encode(decoder: FrozenDecoder, clips: list) -> tuple[torch.Tensor, torch.Tensor]:
    """z_0 (B, T_lat, V, d) and the entity mask (B, V) of the clips (``FrozenDecoder.encode_clip``)."""
    zs, masks = [], []
    with torch.no_grad():
        for c in clips:
            z, m = decoder.encode_clip(*(torch.tensor(x) for x in (c.positions, c.rotations_6d, c.object_poses,
                                                                  c.object_anchors)), c.fps)
            zs.append(z)
            masks.append(m)
    return torch.cat(zs), torch.cat(masks)


Energy = Callable[[dict, float], torch.Tensor]  # (decoded motion, t) -> (B,) Σ_r λ_r(t) E_r


def guidance_energy(clips: list, storyboard_dir: str, objects: dict, decoder: FrozenDecoder,
                    num_states: int = 3) -> Energy:
    """The sampler's raw energy on the clips' own storyboards (module docstring, step 2)."""
    boards = {sb.clip_id: sb for sb in load_storyboard_folder(storyboard_dir, "val")}
    missing = [c.clip_id for c in clips if c.clip_id not in boards]
    if missing:
        raise SystemExit(f"{storyboard_dir}: no val storyboard for {missing[:3]}")
    c = decoder.config
    targets = storyboard_targets([boards[clip.clip_id] for clip in clips], objects, [clip.object_names for clip in clips],
                                 None, None, c.max_humans, c.max_objects, "cpu")
    energy = raw_energy_fn(targets, GuidanceConfig())
    frames = c.num_latent(clips[0].num_frames)

    def total(motion: dict, t: float) -> torch.Tensor:
        pi = torch.full((len(clips), frames, num_states), 1.0 / num_states)  # Algorithm S1's π^(Q)
        return energy(motion, torch.full((len(clips),), t), pi)

    return total


def energy_gradients(motion: dict, energy: Energy, t: float) -> tuple[torch.Tensor, dict]:
    """(B,) Σ_r λ_r(t) E_r of the decoded motion and its gradient ∇_M by motion key."""
    total = energy(motion, t)
    grads = torch.autograd.grad(total.sum(), [motion[k] for k in KEYS], retain_graph=True, allow_unused=True)
    return total, {k: torch.zeros_like(motion[k]) if g is None else g for k, g in zip(KEYS, grads)}


def measure_state(decoder: FrozenDecoder, surrogates: dict, z0: torch.Tensor, z: torch.Tensor,
                  mask: torch.Tensor, energy: Energy, t: float) -> dict[str, dict[str, torch.Tensor]]:
    """Cosines and norm ratios against the exact ∇_z E(D(z)) at the states z (B, T, V, d)."""
    z = z.detach().requires_grad_(True)
    motion = decoder.decode(z, mask)
    _, grads = energy_gradients(motion, energy, t)
    exact = exact_jacobian_transpose(z, motion, grads)
    probes = motion_probes(motion, mask, decoder.config.max_humans, 1.0, torch.Generator().manual_seed(5))
    exact_probe = exact_jacobian_transpose(z, motion, probes)
    rows = {}
    for name, surrogate in surrogates.items():
        with torch.no_grad():
            pred = surrogate(z, motion, grads, mask)
            probe = surrogate(z, motion, probes, mask)
        rows[name] = {**compare(pred, exact), "probe_cosine": batch_cosine(probe, exact_probe)}
    clean = z0.detach().clone().requires_grad_(True)  # the reference operator: (∂D/∂z)ᵀ at z_0
    rows["exact Jacobian at z_0"] = compare(exact_jacobian_transpose(clean, decoder.decode(clean, mask), grads).detach(),
                                            exact)
    rows["exact, no entity mixing"] = compare(slot_diagonal(z, motion, grads, decoder.config.max_humans), exact)
    return rows


def slot_diagonal(z: torch.Tensor, motion: dict, grads: dict, max_humans: int) -> torch.Tensor:
    """Σ_v [(∂D/∂z)ᵀ u_v] at slot v: the exact product without the decoder's cross-slot terms
    (u_v = the cotangent of slot v alone), the best any operator that keeps slots apart can do."""
    out = torch.zeros_like(z)
    for v in range(z.shape[2]):
        own = {}
        for key, g in grads.items():
            index = v if key in dict(HUMAN_KEYS) else v - max_humans
            keep = torch.zeros_like(g)
            if 0 <= index < g.shape[1]:
                keep[:, index] = g[:, index]
            own[key] = keep
        out[:, :, v] = exact_jacobian_transpose(z, motion, own)[:, :, v].detach()
    return out


def compare(pred: torch.Tensor, exact: torch.Tensor) -> dict[str, torch.Tensor]:
    """Per clip: cosine (B,), norm ratio (B,) and the cosine of each entity slot (B, V)."""
    per_slot = torch.stack([batch_cosine(pred[:, :, v], exact[:, :, v]) for v in range(pred.shape[2])], dim=1)
    return {"cosine": batch_cosine(pred, exact), "slot_cosine": per_slot,
            "norm_ratio": pred.flatten(1).norm(dim=1) / exact.flatten(1).norm(dim=1).clamp_min(1e-12)}


def median_ms(fn: Callable[[], object], repeats: int) -> float:
    fn()  # warm-up
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return 1e3 * statistics.median(times)


def time_products(decoder: FrozenDecoder, surrogate: FrozenSurrogate, z: torch.Tensor, mask: torch.Tensor,
                  energy: Energy, t: float, repeats: int) -> dict[str, float]:
    """ms of the Jacobian product alone and of the whole u_raw, exact vs B_ρ."""
    zg = z.detach().requires_grad_(True)
    motion = decoder.decode(zg, mask)
    _, grads = energy_gradients(motion, energy, t)
    out = {"vjp": median_ms(lambda: exact_jacobian_transpose(zg, motion, grads), repeats)}
    with torch.no_grad():
        out["b_rho"] = median_ms(lambda: surrogate(zg, motion, grads, mask), repeats)

    def exact_step() -> torch.Tensor:
        zz = z.detach().requires_grad_(True)
        m = decoder.decode(zz, mask)
        return exact_jacobian_transpose(zz, m, energy_gradients(m, energy, t)[1])

    def surrogate_step() -> torch.Tensor:
        with torch.no_grad():
            m = decoder.decode(z, mask)
        leaves = {k: v.detach().requires_grad_(True) for k, v in m.items()}
        grads_m = energy_gradients(leaves, energy, t)[1]
        with torch.no_grad():
            return surrogate(z, leaves, grads_m, mask)

    out["step_exact"], out["step_b_rho"] = median_ms(exact_step, repeats), median_ms(surrogate_step, repeats)
    return out


def paper_size_timing(grads: dict, z_shape: tuple[int, ...], repeats: int) -> dict[str, float]:
    """VJP of a random decoder of configs/paper.toml's size vs a B_ρ of the paper's shape (ms)."""
    from sketch2colab.models.features import HUMAN_WIDTH, OBJECT_WIDTH, FeatureStats, unpack_motion
    from sketch2colab.models.surrogate import JacobianSurrogate
    from sketch2colab.models.vqvae import MotionVQVAE, VQVAEConfig
    from sketch2colab.pipelines.training.experiment import load_experiment

    cfg = load_experiment(Path(__file__).resolve().parents[1] / "configs" / "paper.toml")
    vq = cfg.vqvae.model
    model = MotionVQVAE(VQVAEConfig(**{**vq.__dict__, "kmeans_init": False})).eval()
    for p in model.parameters():
        p.requires_grad_(False)
    b, n = grads["positions"].shape[0], grads["positions"].shape[2]
    stats = FeatureStats.from_features(torch.randn(64, HUMAN_WIDTH).numpy(), torch.randn(64, OBJECT_WIDTH).numpy())
    mean, std = stats.slot_tensors(vq.max_humans, vq.max_objects)
    z = torch.randn(b, vq.num_latent(n), z_shape[2], vq.latent_dim, requires_grad=True)
    motion = unpack_motion(model.decode(z), mean, std, vq.max_humans)
    surrogate = JacobianSurrogate(cfg.surrogate.model, vq.latent_dim, vq.max_humans, vq.max_objects,
                                  2 ** vq.num_down).eval()
    out = {"vjp": median_ms(lambda: exact_jacobian_transpose(z, motion, grads), repeats)}
    with torch.no_grad():
        out["b_rho"] = median_ms(lambda: surrogate(z, motion, grads), repeats)
    return out


def summarise(per_t: dict[float, dict], names: list[str]) -> None:
    print("\ncosine(B ∇_M E, ∇_z E(D(z))) over the val clips; Σ_r λ_r(t) E_r of models.energies (S50–S52)")
    print(f"{'operator':34}{'t':>5}{'mean cos':>9}{'min cos':>8}{'cos per slot (h0 h1 o)':>24}{'norm ratio':>11}"
          f"{'probe cos':>10}")
    for name in names:
        pooled = {k: torch.cat([per_t[t][name][k] for t in per_t]) for k in per_t[next(iter(per_t))][name]}
        for t, r in [(t, per_t[t][name]) for t in per_t] + [("all", pooled)]:
            slots = " ".join(f"{float(c):.3f}" for c in r["slot_cosine"].mean(0))
            probe = f"{float(r['probe_cosine'].mean()):10.3f}" if "probe_cosine" in r else f"{'-':>10}"
            print(f"{name:34}{t!s:>5}{float(r['cosine'].mean()):9.3f}{float(r['cosine'].min()):8.3f}{slots:>24}"
                  f"{float(r['norm_ratio'].mean()):11.3f}{probe}")


def prepare(args: argparse.Namespace) -> list[Path]:
    """--out mode: data, VQ-VAE, aligner and one surrogate per --conditioning, reused when present."""
    out = Path(args.out)
    motion, sb = build_data(out, args.sequences, args.seed)
    data = [f"data.motion_dir={motion}", f"data.storyboard_dir={sb}", "data.window_frames=120"]
    vq = Path(args.vqvae) if args.vqvae else train_within("vqvae", data, args.vqvae_minutes, out, 30.0)
    al = Path(args.align) if args.align else train_within("align", data + [f"align.vqvae_checkpoint={vq}"],
                                                          args.align_minutes, out, 20.0)
    runs = []
    for conditioning in args.conditioning or ["static", "latent"]:
        sets = data + [f"surrogate.vqvae_checkpoint={vq}", f"surrogate.align_checkpoint={al}",
                       f"surrogate.model.conditioning={conditioning}"] + args.overrides
        runs.append(train_within("surrogate", sets, args.minutes, out / conditioning, 30.0))
    return runs


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--surrogate", action="append", default=[], help="a `s2c train surrogate` run (repeatable)")
    p.add_argument("--out", help="build and train everything in this folder instead (reused when run again)")
    p.add_argument("--ts", default="0.1,0.3,0.5,0.7,0.9", help="flow times of the states (comma-separated)")
    p.add_argument("--clips", type=int, default=32, help="val clips (the batch)")
    p.add_argument("--repeats", type=int, default=5, help="timed repeats (median)")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--paper-timing", action="store_true", help="also time a paper-sized decoder's VJP")
    p.add_argument("--sequences", type=int, default=240, help="--out: generated CORE4D sequences")
    p.add_argument("--vqvae", help="--out: use this VQ-VAE run")
    p.add_argument("--align", help="--out: use this align run")
    p.add_argument("--vqvae-minutes", type=float, default=12.0)
    p.add_argument("--align-minutes", type=float, default=3.0)
    p.add_argument("--minutes", type=float, default=15.0, help="--out: training budget of each surrogate")
    p.add_argument("--conditioning", action="append", help="--out: variants to train (default static, latent)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    runs = [Path(r) for r in args.surrogate] or (prepare(args) if args.out else p.error("give --surrogate or --out"))
    decoder = FrozenDecoder.load(FrozenSurrogate.load(runs[0]).info["vqvae_checkpoint"])
    surrogates = {}
    for run in runs:
        s = FrozenSurrogate.load(run, decoder)
        surrogates[f"B_rho {s.info['model']['conditioning']} ({run.name})"] = s
    info = next(iter(surrogates.values())).info
    frames = info["data"]["window_frames"]
    clips, objects = load_clips(info["data"]["motion_dir"], frames, args.clips)
    energy = guidance_energy(clips, info["data"]["storyboard_dir"], objects, decoder)
    z0, mask = encode(decoder, clips)
    print(f"torch {torch.__version__}, {torch.get_num_threads()} thread(s); VQ-VAE {info['vqvae_checkpoint']} "
          f"(latent {tuple(z0.shape[1:])}); {len(clips)} val clips x {frames} frames, 2 humans + 1 object")
    for name, s in surrogates.items():
        print(f"  {name}: {s.folder}")
    gen = torch.Generator().manual_seed(args.seed)
    ts = [float(t) for t in args.ts.split(",")]
    per_t = {t: measure_state(decoder, surrogates, z0, rf_states(z0, mask, torch.full((len(clips),), t), gen),
                              mask, energy, t) for t in ts}
    summarise(per_t, list(surrogates) + ["exact Jacobian at z_0", "exact, no entity mixing"])
    report_timing(args, decoder, surrogates, z0, mask, energy, per_t)


def report_timing(args, decoder, surrogates, z0, mask, energy, per_t) -> None:
    t = 0.5
    z = rf_states(z0, mask, torch.full((len(z0),), t), torch.Generator().manual_seed(args.seed + 1))
    print(f"\ntime, batched over {len(z0)} clips at t = {t}, median of {args.repeats} (ms):")
    print(f"{'operator':34}{'J^T product: VJP':>18}{'B_rho':>9}{'speed-up':>10}{'u_raw step: exact':>19}"
          f"{'B_rho':>9}{'speed-up':>10}{'cosine (all t)':>16}")
    for name, s in surrogates.items():
        ms = time_products(decoder, s, z, mask, energy, t, args.repeats)
        speed, step_speed = ms["vjp"] / ms["b_rho"], ms["step_exact"] / ms["step_b_rho"]
        cosine = float(torch.cat([per_t[x][name]["cosine"] for x in per_t]).mean())
        met = "met" if speed >= TARGET_SPEEDUP and cosine >= TARGET_COSINE else "MISSED"
        print(f"{name:34}{ms['vjp']:18.2f}{ms['b_rho']:9.2f}{speed:9.1f}x{ms['step_exact']:19.2f}"
              f"{ms['step_b_rho']:9.2f}{step_speed:9.1f}x{cosine:16.3f}  target >= {TARGET_SPEEDUP:g}x at cosine >= "
              f"{TARGET_COSINE:g}: {met}")
    if args.paper_timing:
        motion = decoder.decode(z, mask)
        grads = {k: torch.randn_like(motion[k]) for k in KEYS}
        ms = paper_size_timing(grads, tuple(z.shape), args.repeats)
        print(f"{'paper-size decoder (random)':34}{ms['vjp']:18.2f}{ms['b_rho']:9.2f}{ms['vjp'] / ms['b_rho']:9.1f}x")


if __name__ == "__main__":
    main()
