"""The text–motion evaluator behind FID, R-Precision, MM Dist, Diversity and MModality (Supp. S4.5).

Supp. S4.5 follows "the exact evaluation protocol used by [2, 10, 13]": distribution metrics are
computed on the embeddings of a fixed, separately trained text–motion evaluator (Guo et al.'s
T2M evaluator [10]; InterGen's InterCLIP for two people). This is ours, trained per dataset on
the training split of the reference motion folder (``s2c train evaluator``):

- **Motion encoder** over every entity of a clip — both people and, when the clip has one, the
  object (``models/evaluator_features.py``: features at one common frame rate). Each entity's
  frames are embedded, downsampled in time (strided 1D convolutions, 2^num_down), and all
  (entity, time) tokens go through one Transformer encoder; a masked mean pool and a linear head
  give the embedding. Humans share one type embedding, so swapping the two people leaves the
  embedding unchanged; an absent object is a masked slot.
- **Text encoder**: the frozen all-MiniLM-L6-v2 sentence embedding (``models/evaluator_text.py``)
  under a trainable two-layer projection. A clip with several descriptions is embedded as the
  normalised mean of its projected descriptions.
- **Loss**: symmetric InfoNCE with in-batch negatives and a learned temperature (CLIP);
  clips that share a text are not negatives of each other (the target spreads uniformly over
  them), which matters when a dataset has few distinct texts.

Both embeddings are L2-normalised (d = ``embed_dim``): the Euclidean distances the metrics rank
are monotone in the cosine similarity the loss trains, and MM Dist lies in [0, 2] — not on the
scale of the paper's T2M numbers (another evaluator; compare rows of one report, not across
evaluators).

Notation: ``logit_scale`` -> log(1/τ); ``positives`` -> P_ij = [text_i and text_j coincide].
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from sketch2colab.models.evaluator_text import TEXT_EMBED_DIM
from sketch2colab.models.features import FEATURE_WIDTH, slot_types
from sketch2colab.models.metrics import text_motion_alignment
from sketch2colab.models.metrics.distribution import R_PRECISION_GROUP

MAX_LOGIT_SCALE = math.log(100.0)


@dataclass(frozen=True)
class EvaluatorConfig:
    """Sizes of the evaluator; ``[evaluator.model]`` of a training config.

    Attributes:
        max_humans, max_objects: entity slots (humans first).
        feature_fps: f_c, the common rate every clip is resampled to, Hz.
        width: token width of the motion encoder.
        layers, heads: Transformer encoder depth and heads.
        num_down: stride-2 temporal convolutions before the Transformer.
        embed_dim: d, the shared embedding width.
        text_dim: width of the frozen sentence embedding (384 for all-MiniLM-L6-v2).
        text_hidden: hidden width of the text projection.
        dropout: dropout in the Transformer and the text projection.
        temperature: initial InfoNCE temperature τ.
        learn_temperature: train log(1/τ) (clamped to τ >= 0.01).
    """

    max_humans: int = 2
    max_objects: int = 1
    feature_fps: float = 15.0
    width: int = 64
    layers: int = 2
    heads: int = 4
    num_down: int = 2
    embed_dim: int = 128
    text_dim: int = TEXT_EMBED_DIM
    text_hidden: int = 256
    dropout: float = 0.1
    temperature: float = 0.07
    learn_temperature: bool = True

    def __post_init__(self) -> None:
        for name in ("max_humans", "width", "layers", "heads", "embed_dim", "text_dim", "text_hidden"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.max_objects < 0 or self.num_down < 0:
            raise ValueError(f"max_objects and num_down must be >= 0, got {self.max_objects}, {self.num_down}")
        if self.width % self.heads:
            raise ValueError(f"width ({self.width}) must be divisible by heads ({self.heads})")
        if not self.feature_fps > 0:
            raise ValueError(f"feature_fps must be > 0 Hz, got {self.feature_fps}")
        if not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"dropout must be in [0, 1), got {self.dropout}")
        if not 0.01 <= self.temperature <= 1.0:
            raise ValueError(f"temperature must be in [0.01, 1], got {self.temperature}")


def sinusoidal_positions(length: int, width: int) -> torch.Tensor:
    """(length, width) sine/cosine position codes (Vaswani et al.), width even or odd."""
    pos = torch.arange(length, dtype=torch.float32)[:, None]
    freq = torch.exp(torch.arange(0, width, 2, dtype=torch.float32) * (-math.log(10000.0) / width))
    out = torch.zeros(length, width)
    out[:, 0::2] = torch.sin(pos * freq)
    out[:, 1::2] = torch.cos(pos * freq)[:, : width // 2]
    return out


class MotionEncoder(nn.Module):
    """Clip features (B, V, K, FEATURE_WIDTH) -> unit embeddings (B, d); see the module docstring."""

    def __init__(self, cfg: EvaluatorConfig) -> None:
        super().__init__()
        w = cfg.width
        self.embed = nn.Linear(FEATURE_WIDTH, w)
        self.types = nn.Embedding(3, w)
        self.register_buffer("slot_types", slot_types(cfg.max_humans, cfg.max_objects), persistent=False)
        self.down = nn.ModuleList([nn.Conv1d(w, w, 4, stride=2, padding=1) for _ in range(cfg.num_down)])
        layer = nn.TransformerEncoderLayer(w, cfg.heads, 2 * w, cfg.dropout, activation="gelu",
                                           batch_first=True, norm_first=True)
        self.transformer = nn.TransformerEncoder(layer, cfg.layers, enable_nested_tensor=False)
        self.head = nn.Sequential(nn.LayerNorm(w), nn.Linear(w, cfg.embed_dim))
        self.min_frames = 2 ** cfg.num_down

    def forward(self, features: torch.Tensor, entity_mask: torch.Tensor, frame_mask: torch.Tensor) -> torch.Tensor:
        """Args: features (B, V, K, D) normalised, entity_mask (B, V), frame_mask (B, K). Returns (B, d)."""
        if features.shape[2] < self.min_frames:
            pad = self.min_frames - features.shape[2]
            features, frame_mask = F.pad(features, (0, 0, 0, pad)), F.pad(frame_mask, (0, pad))
        b, v, k, _ = features.shape
        x = self.embed(features) + self.types(self.slot_types)[None, :, None]  # (B, V, K, w)
        x = x.reshape(b * v, k, -1).transpose(1, 2)  # (B·V, w, K)
        frames = frame_mask
        for conv in self.down:
            x = F.gelu(conv(x * frames.repeat_interleave(v, 0)[:, None].to(x.dtype)))  # (B·V, w, K/2)
            frames = frames[:, ::2][:, : x.shape[-1]]
        k = x.shape[-1]
        x = x.transpose(1, 2).reshape(b, v, k, -1) + sinusoidal_positions(k, x.shape[1]).to(x)  # (B, V, K', w)
        valid = (entity_mask[:, :, None] & frames[:, None, :]).reshape(b, v * k)  # (B, V·K')
        h = self.transformer(x.reshape(b, v * k, -1), src_key_padding_mask=~valid)  # (B, V·K', w)
        weights = valid.to(h.dtype)[..., None]
        pooled = (h * weights).sum(1) / weights.sum(1).clamp_min(1.0)  # (B, w)
        return F.normalize(self.head(pooled), dim=-1)


class TextProjection(nn.Module):
    """Frozen sentence embeddings (..., text_dim) -> unit embeddings (..., d)."""

    def __init__(self, cfg: EvaluatorConfig) -> None:
        super().__init__()
        self.net = nn.Sequential(nn.Linear(cfg.text_dim, cfg.text_hidden), nn.GELU(), nn.Dropout(cfg.dropout),
                                 nn.Linear(cfg.text_hidden, cfg.embed_dim))

    def forward(self, frozen: torch.Tensor) -> torch.Tensor:
        return F.normalize(self.net(frozen), dim=-1)


class TextMotionEvaluator(nn.Module):
    """Motion encoder + text projection + learned temperature."""

    def __init__(self, cfg: EvaluatorConfig) -> None:
        super().__init__()
        self.config = cfg
        self.motion = MotionEncoder(cfg)
        self.text = TextProjection(cfg)
        self.logit_scale = nn.Parameter(torch.tensor(math.log(1.0 / cfg.temperature)),
                                        requires_grad=cfg.learn_temperature)

    def forward(self, features: torch.Tensor, entity_mask: torch.Tensor, frame_mask: torch.Tensor,
                frozen_text: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """One training pair batch: motion (B, d), text (B, d) unit embeddings and 1/τ ()."""
        return self.encode_motion(features, entity_mask, frame_mask), self.encode_text(frozen_text), self.scale()

    def encode_motion(self, features: torch.Tensor, entity_mask: torch.Tensor,
                      frame_mask: torch.Tensor) -> torch.Tensor:
        """(B, V, K, D), (B, V), (B, K) -> (B, d) unit rows."""
        return self.motion(features, entity_mask, frame_mask)

    def encode_text(self, frozen: torch.Tensor) -> torch.Tensor:
        """Frozen sentence embeddings (..., text_dim) -> (..., d) unit rows."""
        return self.text(frozen)

    def encode_descriptions(self, frozen: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """A clip text of L descriptions: frozen (B, L, text_dim), mask (B, L) -> (B, d), the
        normalised mean of the projected descriptions."""
        emb = self.text(frozen) * mask[..., None].to(frozen.dtype)  # (B, L, d)
        return F.normalize(emb.sum(1), dim=-1)

    def scale(self) -> torch.Tensor:
        """exp(logit_scale) = 1/τ, with τ >= 0.01."""
        return self.logit_scale.clamp(max=MAX_LOGIT_SCALE).exp()


def contrastive_loss(motion: torch.Tensor, text: torch.Tensor, positives: torch.Tensor,
                     scale: torch.Tensor | float) -> torch.Tensor:
    """Symmetric InfoNCE with in-batch negatives and shared texts as joint positives.

    logits_ij = scale · <m_i, t_j>; the target of row i is uniform over {j : P_ij}; the loss is
    the mean of the motion->text and text->motion cross entropies. With P = I it is CLIP's
    loss (``models.align.info_nce`` at τ = 1/scale).

    Args:
        motion: (B, d) unit motion embeddings.
        text: (B, d) unit text embeddings; row i describes motion i.
        positives: (B, B) bool, symmetric, True on the diagonal.
        scale: 1/τ.
    """
    logits = scale * motion @ text.T  # (B, B)
    target = positives.to(logits.dtype)
    target = target / target.sum(1, keepdim=True)
    m2t = -(target * F.log_softmax(logits, dim=1)).sum(1).mean()
    t2m = -(target * F.log_softmax(logits.T, dim=1)).sum(1).mean()
    return 0.5 * (m2t + t2m)


def shared_text_mask(*keys: torch.Tensor) -> torch.Tensor:
    """(B, B) bool: i and j share a text under any of the (B,) integer key vectors given."""
    out = torch.zeros(len(keys[0]), len(keys[0]), dtype=torch.bool, device=keys[0].device)
    for key in keys:
        out |= key[:, None] == key[None, :]
    return out


def alignment_figures(text: np.ndarray, motion: np.ndarray, text_keys: np.ndarray, rng: np.random.Generator,
                      group_size: int = R_PRECISION_GROUP) -> dict[str, float]:
    """R-Precision / MM Dist of matched pairs against the same figures after shuffling the texts.

    Both use the same groups (``models.metrics.text_motion_alignment``, groups of
    min(group_size, M)); the shuffled texts are a random permutation of the rows.

    Args:
        text, motion: (M, d) embeddings, row i of each from clip i (M >= 2).
        text_keys: (M,) id of each row's text (equal ids = the same text).
        rng: draws the permutation and the groups.
        group_size: R-Precision group (32, the protocol's).

    Returns:
        ``r_precision_top{1,2,3}``, ``mm_dist`` and the same with ``_shuffled``; ``own_text_closer``,
        the share of clips whose own text is nearer than their shuffled text, over clips whose
        shuffled text differs (NaN if none); ``r_precision_group``.
    """
    m = len(text)
    group = min(group_size, m)
    perm = rng.permutation(m)
    groups_seed = int(rng.integers(2 ** 63 - 1))
    out: dict[str, float] = {"r_precision_group": float(group)}
    for suffix, rows in (("", text), ("_shuffled", text[perm])):
        align = text_motion_alignment(rows, motion, np.random.default_rng(groups_seed), group, min(3, group))
        out.update({f"r_precision_top{k + 1}{suffix}": float(v) for k, v in enumerate(align.r_precision)})
        out[f"mm_dist{suffix}"] = align.mm_dist
    differ = np.asarray(text_keys)[perm] != np.asarray(text_keys)
    own = np.linalg.norm(text - motion, axis=1)
    shuffled = np.linalg.norm(text[perm] - motion, axis=1)
    out["own_text_closer"] = float((own < shuffled)[differ].mean()) if differ.any() else float("nan")
    return out
