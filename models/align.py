"""Paired 2D/3D storyboard encoders, the 2D->3D lift and the latent head f_γ (Supp. S1, S2.4, S2.5.5).

Notation (code -> paper):
    enc2d[y], enc3d[y]   -> E_y^2D, E_y^3D for y in {kf, tr, o}; embeddings s_y^2D, s_y^3D in R^{d_e}
    lift                 -> K̂_3D, T̂_3D, the 3D proxies of 2D keyposes / trajectories (S2.4)
    latent_head          -> f_γ : R^{T_lat x V x d} -> R^{d_e}
    latent_loss          -> L_lat (S34);  latent_energy -> E_lat (S35)
    info_nce             -> InfoNCE with in-batch negatives, temperature 0.07

Embeddings are L2-normalised. 2D inputs are taken to normalised camera rays
((u - c_x) / f_x, (v - c_y) / f_y), so the encoders do not depend on canvas size or focal
length; the camera extrinsics enter as one extra token. The lift (``models/lift.py``,
``lift = "camera_ray"``) predicts each point's depth along its camera ray relative to the
person's ground depth and unprojects through the storyboard camera, so K̂_3D / T̂_3D are world
metres; ``lift = "origin_depth"`` keeps the first heads (depth relative to the camera's
distance to the world origin) as the baseline ``benchmarks/lift.py`` compares against.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from sketch2colab.datasets.skeleton import NUM_JOINTS, TRAJECTORY_JOINTS
from sketch2colab.models.features import OBJECT_WIDTH
from sketch2colab.models.lift import CameraRayLift, camera_rays, unproject_rays

CONDITIONS: tuple[str, ...] = ("kf", "tr", "o")
LIFTS: tuple[str, ...] = ("camera_ray", "origin_depth")


@dataclass(frozen=True)
class AlignConfig:
    """Sizes of the alignment encoders (d_e = 256, τ = 0.07, λ_NCE = 0.1 from Supp. S2.5.5)."""

    max_humans: int = 2
    max_objects: int = 1
    embed_dim: int = 256
    width: int = 128
    layers: int = 2
    heads: int = 4
    trajectory_points: int = 32
    silhouette_size: int = 32
    temperature: float = 0.07
    lambda_nce: float = 0.1
    weight_lift: float = 1.0
    weight_latent: float = 1.0
    lift: str = "camera_ray"
    lift_width: int = 128
    weight_bone: float = 1.0

    def __post_init__(self) -> None:
        for name in ("max_humans", "embed_dim", "width", "layers", "heads", "trajectory_points"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.width % self.heads:
            raise ValueError(f"width {self.width} must be divisible by heads {self.heads}")
        if self.silhouette_size < 8 or self.silhouette_size % 4:
            raise ValueError(f"silhouette_size must be a multiple of 4 and >= 8, got {self.silhouette_size}")
        if self.temperature <= 0:
            raise ValueError(f"temperature must be > 0, got {self.temperature}")
        if self.lift not in LIFTS:
            raise ValueError(f"lift must be one of {LIFTS}, got {self.lift!r}")
        if self.lift_width < 8 or min(self.weight_lift, self.weight_latent, self.weight_bone) < 0:
            raise ValueError(f"lift_width must be >= 8 and loss weights >= 0, got {self.lift_width}, "
                             f"{(self.weight_lift, self.weight_latent, self.weight_bone)}")


def info_nce(a: torch.Tensor, b: torch.Tensor, temperature: float = 0.07,
             mask: torch.Tensor | None = None) -> torch.Tensor:
    """Symmetric InfoNCE with in-batch negatives: rows i of a and b are the positive pairs.

    Args:
        a, b: (B, d) embeddings (cosine similarity is used).
        temperature: τ.
        mask: (B,) rows that take part (others are neither positives nor negatives).
    """
    if mask is not None:
        a, b = a[mask], b[mask]
    if len(a) < 2:
        return a.sum() * 0.0 + b.sum() * 0.0
    logits = F.normalize(a, dim=-1) @ F.normalize(b, dim=-1).T / temperature  # (B, B)
    target = torch.arange(len(a), device=a.device)
    return 0.5 * (F.cross_entropy(logits, target) + F.cross_entropy(logits.T, target))


class TokenSetEncoder(nn.Module):
    """Tokens (B, T, C_in) + mask -> contextual tokens (B, T, W) and a pooled embedding (B, d_e)."""

    def __init__(self, c_in: int, cfg: AlignConfig) -> None:
        super().__init__()
        self.inp = nn.Sequential(nn.Linear(c_in, cfg.width), nn.GELU(), nn.Linear(cfg.width, cfg.width))
        layer = nn.TransformerEncoderLayer(cfg.width, cfg.heads, 2 * cfg.width, dropout=0.0,
                                           batch_first=True, norm_first=True)
        self.body = nn.TransformerEncoder(layer, cfg.layers, enable_nested_tensor=False)
        self.out = nn.Linear(cfg.width, cfg.embed_dim)

    def forward(self, tokens: torch.Tensor, mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        mask = mask.clone()
        mask[:, 0] |= ~mask.any(dim=1)  # keep one token so attention never sees an empty set
        h = self.body(self.inp(tokens), src_key_padding_mask=~mask)  # (B, T, W)
        w = mask[..., None].to(h.dtype)
        pooled = (h * w).sum(1) / w.sum(1).clamp_min(1.0)
        return h, F.normalize(self.out(pooled), dim=-1)


class SilhouetteCNN(nn.Module):
    """(M, 1, s, s) masks in [0, 1] -> (M, width) features."""

    def __init__(self, cfg: AlignConfig) -> None:
        super().__init__()
        self.net = nn.Sequential(
            nn.Conv2d(1, 16, 3, stride=2, padding=1), nn.GELU(), nn.Conv2d(16, 32, 3, stride=2, padding=1),
            nn.GELU(), nn.Conv2d(32, 64, 3, stride=2, padding=1), nn.GELU(), nn.AdaptiveAvgPool2d(2),
            nn.Flatten(), nn.Linear(256, cfg.width))

    def forward(self, masks: torch.Tensor) -> torch.Tensor:
        return self.net(masks)


def _camera_token(batch: dict) -> torch.Tensor:
    """(B, 1, 12): the extrinsics [R | t] flattened."""
    return batch["world_to_camera"][:, :3, :4].reshape(-1, 1, 12)


class StoryboardAligner(nn.Module):
    """E_y^2D, E_y^3D (y ∈ {kf, tr, o}), the lift heads and f_γ over collated storyboard batches."""

    def __init__(self, cfg: AlignConfig, latent_dim: int | None = None) -> None:
        super().__init__()
        self.cfg = cfg
        j, p, nt = NUM_JOINTS, cfg.trajectory_points, len(TRAJECTORY_JOINTS)
        extra = 1 + cfg.max_humans  # time + human one-hot
        self.cam = nn.Linear(12, cfg.width)
        self.enc2d = nn.ModuleDict({"kf": TokenSetEncoder(j * 3 + extra, cfg),
                                    "tr": TokenSetEncoder(p * 2 + cfg.max_humans + nt, cfg),
                                    "o": TokenSetEncoder(cfg.width + 1 + cfg.max_objects, cfg)})
        self.enc3d = nn.ModuleDict({"kf": TokenSetEncoder(j * 3 + extra, cfg),
                                    "tr": TokenSetEncoder(p * 3 + cfg.max_humans + nt, cfg),
                                    "o": TokenSetEncoder(OBJECT_WIDTH + 1 + cfg.max_objects, cfg)})
        self.silhouettes = SilhouetteCNN(cfg)
        if cfg.lift == "camera_ray":
            self.lift = CameraRayLift(cfg.max_humans, cfg.lift_width)
        else:  # "origin_depth": the first heads, kept as the baseline of benchmarks/lift.py
            self.lift_kf = nn.Linear(cfg.width, j * 3)  # per joint: log-depth, ray correction (2)
            self.lift_tr = nn.Linear(cfg.width, p * 3)
        self.latent_head = None
        if latent_dim is not None:
            self.latent_head = nn.Sequential(nn.LayerNorm(latent_dim), nn.Linear(latent_dim, cfg.width),
                                             nn.GELU(), nn.Linear(cfg.width, cfg.width))
            self.latent_out = nn.Linear(cfg.width, cfg.embed_dim)

    def _with_camera(self, enc: TokenSetEncoder, tokens: torch.Tensor, mask: torch.Tensor, batch: dict):
        """Prepend the camera token to the 2D tokens (it is always present)."""
        cam = self.cam(_camera_token(batch))  # (B, 1, W)
        h0 = torch.cat([cam, enc.inp(tokens)], dim=1)
        m = torch.cat([torch.ones_like(mask[:, :1]), mask], dim=1)
        h = enc.body(h0, src_key_padding_mask=~m)
        w = m[..., None].to(h.dtype)
        return h[:, 1:], F.normalize(enc.out((h * w).sum(1) / w.sum(1)), dim=-1)

    def _kf_tokens(self, points: torch.Tensor, batch: dict) -> tuple[torch.Tensor, torch.Tensor]:
        """points (B, K, H, 22, C) -> tokens (B, K*H, 22*3 + 1 + H) with a z=0 pad for 2D; mask."""
        b, k, h = points.shape[:3]
        pts = F.pad(points, (0, 3 - points.shape[-1])).flatten(-2)  # (B, K, H, 66)
        t = batch["kf_time"][:, :, None, None].expand(b, k, h, 1)
        hid = torch.eye(h, device=points.device)[None, None].expand(b, k, h, h)
        mask = batch["kf_mask"][:, :, None] & batch["kf_human_mask"][:, None, :]
        return torch.cat([pts, t, hid], -1).reshape(b, k * h, -1), mask.reshape(b, k * h)

    def _tr_tokens(self, points: torch.Tensor) -> torch.Tensor:
        """(B, S, P, C) with S = H * |TRAJECTORY_JOINTS| -> (B, S, P*C + H + |TJ|)."""
        b, s = points.shape[:2]
        nt, h = len(TRAJECTORY_JOINTS), self.cfg.max_humans
        ids = torch.cat([torch.eye(h).repeat_interleave(nt, 0), torch.eye(nt).repeat(h, 1)], -1)
        return torch.cat([points.flatten(-2), ids.to(points)[None].expand(b, s, -1)], -1)

    def _o_tokens(self, feats: torch.Tensor, batch: dict) -> tuple[torch.Tensor, torch.Tensor]:
        """feats (B, O, K, C) -> tokens (B, O*K, C + 1 + O) and mask."""
        b, o, k = feats.shape[:3]
        t = batch["kf_time"][:, None, :, None].expand(b, o, k, 1)
        oid = torch.eye(o, device=feats.device)[None, :, None].expand(b, o, k, o)
        mask = batch["obj_mask"][:, :, None] & batch["kf_mask"][:, None, :]
        return torch.cat([feats, t, oid], -1).reshape(b, o * k, -1), mask.reshape(b, o * k)

    def encode_2d(self, batch: dict) -> dict[str, torch.Tensor]:
        """s_y^2D (B, d_e) for each y, plus the lifts K̂_3D (B, K, H, 22, 3) and T̂_3D (B, S, P, 3)."""
        rays_kf = camera_rays(batch["kf_2d"], batch["intrinsics"])
        tokens, mask = self._kf_tokens(rays_kf, batch)
        hk, s_kf = self._with_camera(self.enc2d["kf"], tokens, mask, batch)
        rays_tr = camera_rays(batch["tr_2d"], batch["intrinsics"])
        ht, s_tr = self._with_camera(self.enc2d["tr"], self._tr_tokens(rays_tr), batch["tr_mask"], batch)
        sil = batch["sil"]  # (B, O, K, s, s)
        feats = self.silhouettes(sil.reshape(-1, 1, *sil.shape[-2:])).reshape(*sil.shape[:3], -1)
        tokens, mask = self._o_tokens(feats, batch)
        _, s_o = self._with_camera(self.enc2d["o"], tokens, mask, batch)
        if self.cfg.lift == "camera_ray":
            lifted = self.lift(batch)
        else:
            lifted = self._origin_depth_lift(hk, ht, rays_kf, rays_tr, batch)
        return {"kf": s_kf, "tr": s_tr, "o": s_o, "kf_3d": lifted["kf_3d"], "tr_3d": lifted["tr_3d"]}

    def _origin_depth_lift(self, hk: torch.Tensor, ht: torch.Tensor, rays_kf: torch.Tensor, rays_tr: torch.Tensor,
                           batch: dict) -> dict[str, torch.Tensor]:
        """The first lift (``lift = "origin_depth"``): linear heads on the E^2D tokens predict a
        log-depth relative to |t|, the camera's distance to the world origin, and a ray offset."""
        b, k, h = batch["kf_2d"].shape[:3]
        ref = batch["world_to_camera"][:, :3, 3].norm(dim=-1).clamp_min(0.5)

        def depth(raw: torch.Tensor) -> torch.Tensor:
            return ref.reshape(-1, *([1] * (raw.ndim - 1))) * torch.exp(raw.clamp(-3.0, 3.0))

        lift = self.lift_kf(hk).reshape(b, k, h, NUM_JOINTS, 3)
        kf_3d = unproject_rays(rays_kf + 0.05 * lift[..., 1:], depth(lift[..., 0]),
                               batch["world_to_camera"], batch["orthographic"])
        lt = self.lift_tr(ht).reshape(*rays_tr.shape[:3], 3)
        tr_3d = unproject_rays(rays_tr + 0.05 * lt[..., 1:], depth(lt[..., 0]),
                               batch["world_to_camera"], batch["orthographic"])
        return {"kf_3d": kf_3d, "tr_3d": tr_3d}

    def encode_3d(self, batch: dict) -> dict[str, torch.Tensor]:
        """s_y^3D (B, d_e) from the 3D targets: keyposes, trajectory points, object pose + anchors."""
        tokens, mask = self._kf_tokens(batch["kf_3d"], batch)
        _, s_kf = self.enc3d["kf"](tokens, mask)
        _, s_tr = self.enc3d["tr"](self._tr_tokens(batch["tr_3d"]), batch["tr_mask"])
        tokens, mask = self._o_tokens(batch["obj_3d"], batch)
        _, s_o = self.enc3d["o"](tokens, mask)
        return {"kf": s_kf, "tr": s_tr, "o": s_o}

    def project_latent(self, z: torch.Tensor, entity_mask: torch.Tensor) -> torch.Tensor:
        """f_γ(z): (B, T_lat, V, d) -> (B, d_e), masked mean over tokens, L2-normalised."""
        if self.latent_head is None:
            raise RuntimeError("this aligner was built without a latent head (latent_dim=None)")
        h = self.latent_head(z)  # (B, T, V, W)
        w = entity_mask[:, None, :, None].to(h.dtype).expand(*h.shape[:3], 1)
        return F.normalize(self.latent_out((h * w).sum((1, 2)) / w.sum((1, 2)).clamp_min(1.0)), dim=-1)


def condition_masks(batch: dict) -> dict[str, torch.Tensor]:
    """(B,) bool per condition y: the clip has keyframes / trajectories / objects."""
    return {"kf": batch["kf_mask"].any(1), "tr": batch["tr_mask"].any(1),
            "o": batch["obj_mask"].any(1) & batch["kf_mask"].any(1)}


def latent_loss(f_z: torch.Tensor, s3d: dict[str, torch.Tensor], masks: dict[str, torch.Tensor],
                temperature: float = 0.07, lambda_nce: float = 0.1) -> torch.Tensor:
    """L_lat = Σ_y ||f_γ(z) - sg[s_y^3D]||² + λ_NCE InfoNCE(f_γ(z), s_y^3D)   (Eq. S34).

    The squared error is averaged over the clips that have condition y.
    """
    total = f_z.new_zeros(())
    for y in CONDITIONS:
        m = masks[y].to(f_z.dtype)
        mse = ((f_z - s3d[y].detach()).pow(2).sum(-1) * m).sum() / m.sum().clamp_min(1.0)
        total = total + mse + lambda_nce * info_nce(f_z, s3d[y], temperature, masks[y])
    return total


def latent_energy(f_z: torch.Tensor, s2d: dict[str, torch.Tensor],
                  masks: dict[str, torch.Tensor] | None = None) -> torch.Tensor:
    """E_lat(z) = Σ_y ||f_γ(z) - s_y^2D||²  (Eq. S35), one value per clip: (B,)."""
    total = f_z.new_zeros(f_z.shape[0])
    for y in CONDITIONS:
        term = (f_z - s2d[y]).pow(2).sum(-1)
        total = total + (term * masks[y].to(term.dtype) if masks is not None else term)
    return total
