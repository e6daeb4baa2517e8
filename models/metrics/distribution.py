"""Distribution-level metrics from evaluator embeddings (Supp. S4.5; T2M [10] / InterGen code).

All functions take embeddings as (M, D) arrays (numpy or torch) from a fixed text-motion
evaluator and follow the conventions of T2M's ``eval_t2m`` / InterGen's ``evaluator``:

- **FID**: Fréchet distance between Gaussians fitted to generated and real motion embeddings
  (mean, ``np.cov(rowvar=False)``, i.e. unbiased covariance).
- **R-Precision top-1/2/3** and **MM Dist**: the paired samples are shuffled with the given
  generator and cut into groups of 32 (an incomplete last group is dropped, as the reference
  loader's ``drop_last=True``). In each group the 32 × 32 Euclidean distances between text
  embeddings (rows, the queries) and motion embeddings are ranked per text; top-k accuracy is
  the share of texts whose own motion is among the k nearest (ties broken by index, a stable
  sort). MM Dist is the mean distance of matched text-motion pairs over the same samples.
- **Diversity**: mean distance over 300 random pairs, drawn as two index sets of 300 without
  replacement (needs at least 300 samples).
- **MultiModality**: for (T, R, D) embeddings of R generations per text, the mean distance over
  10 random generation pairs per text, the same index pairs for every text.

Randomness is explicit: every sampling function takes a ``numpy.random.Generator``.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from sketch2colab.models.metrics.validation import as_embeddings

R_PRECISION_GROUP = 32
R_PRECISION_TOP_K = 3
DIVERSITY_PAIRS = 300
MULTIMODALITY_PAIRS = 10


class Alignment(NamedTuple):
    """Text-motion alignment: ``r_precision`` (top_k,) top-1…top-k accuracy, ``mm_dist``, and
    ``num_samples`` the number of pairs that entered (whole groups only)."""

    r_precision: np.ndarray
    mm_dist: float
    num_samples: int


def embedding_statistics(embeddings: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean (D,) and unbiased covariance (D, D) of (M, D) embeddings, M >= 2."""
    emb = as_embeddings("embeddings", embeddings)
    if emb.shape[0] < 2:
        raise ValueError(f"FID statistics need at least 2 embeddings, got {emb.shape[0]}")
    return emb.mean(axis=0), np.cov(emb, rowvar=False).reshape(emb.shape[1], emb.shape[1])


def _rank_clipped(values: np.ndarray) -> np.ndarray:
    """Eigenvalues of a symmetric PSD matrix with round-off set to 0.

    Values at or below ``numpy.linalg.matrix_rank``'s tolerance (max |λ| · D · eps) are zero up to
    round-off, positive or negative; they are set to 0 before the square root, which would
    otherwise turn ~1e-16 of round-off into ~1e-8 per null direction (a rank-deficient
    covariance, M < D, has D − M + 1 of them).
    """
    tol = np.abs(values).max(initial=0.0) * values.shape[-1] * np.finfo(values.dtype).eps
    return np.where(values > tol, values, 0.0)


def _psd_sqrt(matrix: np.ndarray) -> np.ndarray:
    """Symmetric square root of a symmetric PSD matrix via eigh, round-off eigenvalues set to 0."""
    values, vectors = np.linalg.eigh((matrix + matrix.T) / 2)
    return (vectors * np.sqrt(_rank_clipped(values))) @ vectors.T


def trace_sqrt_product(sigma1: np.ndarray, sigma2: np.ndarray) -> float:
    """tr((Σ1 Σ2)^½) computed stably.

    Σ1 Σ2 is similar to the symmetric PSD matrix Σ1^½ Σ2 Σ1^½ (conjugate by Σ1^½), so both have
    the same non-negative eigenvalues λ_i and tr((Σ1 Σ2)^½) = Σ_i √λ_i. Using ``eigh`` on the
    symmetric form gives real eigenvalues directly: no complex ``sqrtm`` output to discard and no
    ε·I offset for singular covariances (which scipy-``sqrtm`` based reference code needs when
    M < D); eigenvalues at round-off level (either sign) are set to 0 (``_rank_clipped``).
    """
    root = _psd_sqrt(sigma1)
    middle = root @ sigma2 @ root  # (D, D) symmetric PSD
    values = np.linalg.eigvalsh((middle + middle.T) / 2)
    return float(np.sqrt(_rank_clipped(values)).sum())


def frechet_distance(mu1: np.ndarray, sigma1: np.ndarray, mu2: np.ndarray, sigma2: np.ndarray) -> float:
    """d² = ‖μ1 − μ2‖² + tr(Σ1) + tr(Σ2) − 2 tr((Σ1 Σ2)^½) between two Gaussians.

    Args:
        mu1, mu2: (D,) means.
        sigma1, sigma2: (D, D) covariances.
    """
    m1, m2 = as_embeddings("mu1", mu1, 1), as_embeddings("mu2", mu2, 1)
    s1, s2 = as_embeddings("sigma1", sigma1), as_embeddings("sigma2", sigma2)
    dim = m1.shape[0]
    if m2.shape != (dim,) or s1.shape != (dim, dim) or s2.shape != (dim, dim):
        raise ValueError(f"Fréchet distance needs means (D,) and covariances (D, D) of one D, got "
                         f"{m1.shape}, {s1.shape}, {m2.shape}, {s2.shape}")
    diff = m1 - m2
    return float(diff @ diff + np.trace(s1) + np.trace(s2) - 2.0 * trace_sqrt_product(s1, s2))


def fid(generated: np.ndarray, reference: np.ndarray) -> float:
    """FID between (M1, D) generated and (M2, D) reference motion embeddings."""
    return frechet_distance(*embedding_statistics(generated), *embedding_statistics(reference))


def euclidean_distance_matrix(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Pairwise L2 distances (..., M, P) between (..., M, D) and (..., P, D)."""
    squared = ((a ** 2).sum(-1)[..., :, None] + (b ** 2).sum(-1)[..., None, :]
               - 2.0 * a @ np.swapaxes(b, -1, -2))
    return np.sqrt(np.clip(squared, 0.0, None))


def text_motion_alignment(text: np.ndarray, motion: np.ndarray, rng: np.random.Generator,
                          group_size: int = R_PRECISION_GROUP, top_k: int = R_PRECISION_TOP_K) -> Alignment:
    """R-Precision top-1…top-k and MM Dist in shuffled groups (see the module docstring).

    Args:
        text: (M, D) text embeddings; row i describes motion i.
        motion: (M, D) motion embeddings.
        rng: generator for the shuffle.
        group_size: samples per group (32).
        top_k: largest k reported (3).

    Returns:
        :class:`Alignment`.
    """
    txt, mot = as_embeddings("text", text), as_embeddings("motion", motion)
    if txt.shape != mot.shape:
        raise ValueError(f"text and motion embeddings must have one shape, got {txt.shape} and {mot.shape}")
    if not 1 <= top_k <= group_size:
        raise ValueError(f"top_k must lie in [1, group_size={group_size}], got {top_k}")
    groups = txt.shape[0] // group_size
    if groups == 0:
        raise ValueError(f"R-Precision needs at least group_size={group_size} pairs, got {txt.shape[0]}")
    order = rng.permutation(txt.shape[0])[: groups * group_size].reshape(groups, group_size)  # (G, S)
    dist = euclidean_distance_matrix(txt[order], mot[order])  # (G, S, S)
    ranked = np.argsort(dist, axis=2, kind="stable")[..., :top_k]  # (G, S, k)
    hit = ranked == np.arange(group_size)[None, :, None]  # (G, S, k)
    within_k = np.cumsum(hit, axis=2) > 0  # (G, S, k)
    matched = np.diagonal(dist, axis1=1, axis2=2)  # (G, S)
    return Alignment(within_k.mean(axis=(0, 1)), float(matched.mean()), groups * group_size)


def diversity(embeddings: np.ndarray, rng: np.random.Generator, num_pairs: int = DIVERSITY_PAIRS) -> float:
    """Mean L2 over ``num_pairs`` random pairs of (M, D) embeddings (M >= num_pairs)."""
    emb = as_embeddings("embeddings", embeddings)
    if emb.shape[0] < num_pairs:
        raise ValueError(f"Diversity with {num_pairs} pairs needs at least {num_pairs} samples, got {emb.shape[0]}")
    first = rng.choice(emb.shape[0], num_pairs, replace=False)
    second = rng.choice(emb.shape[0], num_pairs, replace=False)
    return float(np.linalg.norm(emb[first] - emb[second], axis=1).mean())


def multimodality(embeddings: np.ndarray, rng: np.random.Generator,
                  num_pairs: int = MULTIMODALITY_PAIRS) -> float:
    """Mean L2 between generations of the same text.

    Args:
        embeddings: (T, R, D), R generations for each of T texts (R >= num_pairs).
        rng: generator for the pair indices (shared by all texts, as in T2M).
        num_pairs: pairs per text (10).
    """
    emb = as_embeddings("embeddings", embeddings, ndim=3)
    if emb.shape[1] < num_pairs:
        raise ValueError(f"MultiModality with {num_pairs} pairs needs at least {num_pairs} generations "
                         f"per text, got {emb.shape[1]}")
    first = rng.choice(emb.shape[1], num_pairs, replace=False)
    second = rng.choice(emb.shape[1], num_pairs, replace=False)
    return float(np.linalg.norm(emb[:, first] - emb[:, second], axis=2).mean())
