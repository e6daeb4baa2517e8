"""Storyboard conditions as the denoiser consumes them: lift-then-fuse (Supp. S2.4).

The 2D storyboard of a batch (``pipelines/training/data.collate_batch``) goes through the
frozen alignment encoders once: their lift heads give the 3D proxies K̂_3D (keyposes) and
T̂_3D (trajectory paths), their 2D encoders the embeddings s_y^2D, and their silhouette CNN
one feature per object and keyframe. The same path runs at training and at sampling time;
``oracle=True`` feeds the storyboard's stored 3D targets instead of the lifts (diagnostics
only: real storyboards have no 3D targets).

Notation (code -> paper):
    keyposes_3d (B, K, H, 22, 3)  -> K̂_3D[k], world metres
    keyframe_time (B, K)          -> the keyframe's frame ν(k) − 1 over N − 1, in [0, 1]
    paths_3d (B, S, P, 3)         -> T̂_3D^(h,j), S = H · |TRAJECTORY_JOINTS| slots (human-major)
    path_interval (B, S, 2)       -> [n_beg, n_end] over N − 1, in [0, 1]
    embeddings (B, 3, d_e)        -> s_kf^2D, s_tr^2D, s_o^2D
    text (B, 384), text_mask (B,) -> the clip's frozen sentence embedding, when the optional text
                                     route is used (zeros and False otherwise)
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, fields, replace
from typing import Sequence

import numpy as np
import torch

from sketch2colab.models.evaluator_text import TEXT_EMBED_DIM, TextEmbeddingCache, split_descriptions


@dataclass(frozen=True)
class Conditions:
    """Lifted, batched storyboard conditions (see the module docstring for shapes).

    ``keep`` (B,) is False for clips whose conditions are dropped (classifier-free guidance):
    every route then contributes nothing for them.
    """

    keyposes_3d: torch.Tensor
    keyframe_time: torch.Tensor
    keyframe_mask: torch.Tensor
    human_mask: torch.Tensor
    paths_3d: torch.Tensor
    path_interval: torch.Tensor
    path_mask: torch.Tensor
    silhouette_features: torch.Tensor
    object_mask: torch.Tensor
    embeddings: torch.Tensor
    embedding_mask: torch.Tensor
    keep: torch.Tensor
    text: torch.Tensor
    text_mask: torch.Tensor

    @property
    def batch_size(self) -> int:
        return self.keep.shape[0]

    def to(self, device: torch.device | str) -> "Conditions":
        return replace(self, **{f.name: getattr(self, f.name).to(device) for f in fields(self)})

    def dropped(self, keep: torch.Tensor) -> "Conditions":
        """The same conditions with ``keep`` ANDed in (False drops a clip's conditions)."""
        return replace(self, keep=self.keep & keep.to(self.keep.device))

    def unconditional(self) -> "Conditions":
        """Every clip's conditions dropped (the v_uncond of CFG)."""
        return replace(self, keep=torch.zeros_like(self.keep))

    @functools.cached_property
    def with_unconditional(self) -> "Conditions":
        """``concat(self, self.unconditional())``, the batch of both CFG passes; built once per
        object (conditions are immutable), so a sampler's every step reuses it and the route
        features the network caches on it (``LatentUNet.route_features``)."""
        return Conditions.concat(self, self.unconditional())

    @staticmethod
    def concat(*parts: "Conditions") -> "Conditions":
        """Stack conditions of several batches along the batch axis. Parts padded to different
        K (keyframes), S or O are zero-padded to the largest, as ``collate_batch`` pads a batch:
        the padding is masked out (keyframe / path / object masks False)."""
        return Conditions(**{f.name: _cat_padded([getattr(p, f.name) for p in parts]) for f in fields(Conditions)})

    def select(self, index: torch.Tensor) -> "Conditions":
        """Rows ``index`` of every tensor (e.g. a permutation: shuffled storyboards)."""
        return replace(self, **{f.name: getattr(self, f.name)[index] for f in fields(self)})


def _cat_padded(tensors: Sequence[torch.Tensor]) -> torch.Tensor:
    """``torch.cat`` along dim 0 after zero-padding every other axis to the largest size."""
    size = [max(t.shape[d] for t in tensors) for d in range(1, tensors[0].dim())]
    padded = []
    for t in tensors:
        pad = [p for d in reversed(range(1, t.dim())) for p in (0, size[d - 1] - t.shape[d])]
        padded.append(torch.nn.functional.pad(t, pad) if any(pad) else t)
    return torch.cat(padded)


def clip_text_embeddings(texts: Sequence[str], cache: TextEmbeddingCache) -> tuple[torch.Tensor, torch.Tensor]:
    """The text route's input: per clip, the mean of its descriptions' frozen embeddings,
    renormalised to unit length (InterHuman has three descriptions per clip).

    Args:
        texts: (B,) clip texts (``evaluator_text.clip_text``); "" = no text.
        cache: the frozen sentence embeddings.

    Returns:
        text (B, dim) float32 (zero rows without text) and text_mask (B,) bool.
    """
    rows = np.zeros((len(texts), cache.dim), np.float32)
    for i, text in enumerate(texts):
        if text.strip():
            mean = cache.embed(split_descriptions(text)).mean(0)
            rows[i] = mean / max(float(np.linalg.norm(mean)), 1e-12)
    return torch.from_numpy(rows), torch.tensor([bool(t.strip()) for t in texts], dtype=torch.bool)


@torch.no_grad()
def build_conditions(batch: dict, aligner: torch.nn.Module, num_frames: int, oracle: bool = False,
                     text_cache: TextEmbeddingCache | None = None) -> Conditions:
    """Lift a collated storyboard batch with the frozen aligner (Supp. S2.4).

    Args:
        batch: a batch of ``collate_batch`` with storyboards (kf_*, tr_*, sil, camera ...),
            including ``tr_interval`` (B, S, 2) active intervals in frames, and ``text`` (B,).
        aligner: a trained, frozen ``models.align.StoryboardAligner``.
        num_frames: N of the clips.
        oracle: use the stored 3D targets instead of the lifted proxies (diagnostics).
        text_cache: embed the clip texts for the text route (None: no text, the default).
    """
    lifted = aligner.encode_2d(batch)
    sil = batch["sil"]  # (B, O, K, s, s)
    feats = aligner.silhouettes(sil.reshape(-1, 1, *sil.shape[-2:]).float()).reshape(*sil.shape[:3], -1)
    kf_mask, obj_mask = batch["kf_mask"], batch["obj_mask"]
    emb_mask = torch.stack([kf_mask.any(1), batch["tr_mask"].any(1), obj_mask.any(1) & kf_mask.any(1)], 1)
    b = kf_mask.shape[0]
    if text_cache is not None:
        text, text_mask = clip_text_embeddings(batch["text"], text_cache)
    else:
        text, text_mask = torch.zeros(b, TEXT_EMBED_DIM), torch.zeros(b, dtype=torch.bool)
    return Conditions(
        keyposes_3d=(batch["kf_3d"] if oracle else lifted["kf_3d"]).float(),
        keyframe_time=batch["kf_time"].float(),
        keyframe_mask=kf_mask,
        human_mask=batch["kf_human_mask"],
        paths_3d=(batch["tr_3d"] if oracle else lifted["tr_3d"]).float(),
        path_interval=batch["tr_interval"].float() / max(num_frames - 1, 1),
        path_mask=batch["tr_mask"],
        silhouette_features=feats.float(),
        object_mask=obj_mask,
        embeddings=torch.stack([lifted["kf"], lifted["tr"], lifted["o"]], 1).float(),
        embedding_mask=emb_mask,
        keep=torch.ones(b, dtype=torch.bool, device=kf_mask.device),
        text=text.to(kf_mask.device),
        text_mask=text_mask.to(kf_mask.device),
    )
