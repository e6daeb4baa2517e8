"""Input checks shared by the metric functions: tensors in, one-line messages out.

Metrics are evaluation code: they take numpy arrays or torch tensors, compute in float64
and never need gradients. A wrong shape or a NaN in an input is a caller's error and raises
``ValueError`` naming the argument, the expected shape and the shape found.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

Dim = int | str | None


def as_float(name: str, value: object, shape: Sequence[Dim],
             sizes: dict[str, int] | None = None) -> torch.Tensor:
    """``value`` as a float64 tensor, checked against ``shape``.

    Args:
        name: argument name used in error messages.
        value: numpy array, torch tensor or nested sequence.
        shape: expected shape; an int must match exactly, ``None`` matches anything and a
            string names a dimension that must agree across calls sharing ``sizes``.
        sizes: named dimension sizes seen so far (updated in place).

    Returns:
        float64 tensor (detached, on the input's device).
    """
    tensor = torch.as_tensor(value).detach().to(torch.float64)
    check_shape(name, tensor, shape, sizes)
    if not bool(torch.isfinite(tensor).all()):
        raise ValueError(f"{name} contains NaN or inf")
    return tensor


def as_bool(name: str, value: object, shape: Sequence[Dim],
            sizes: dict[str, int] | None = None) -> torch.Tensor:
    """``value`` as a bool tensor checked against ``shape`` (see :func:`as_float`)."""
    tensor = torch.as_tensor(value).detach()
    if tensor.dtype != torch.bool:
        raise ValueError(f"{name} must be a bool mask, got dtype {tensor.dtype}")
    check_shape(name, tensor, shape, sizes)
    return tensor


def as_index(name: str, value: object, shape: Sequence[Dim],
             sizes: dict[str, int] | None = None) -> torch.Tensor:
    """``value`` as an int64 tensor checked against ``shape`` (see :func:`as_float`)."""
    tensor = torch.as_tensor(value).detach()
    if tensor.dtype.is_floating_point or tensor.dtype == torch.bool:
        raise ValueError(f"{name} must hold integers, got dtype {tensor.dtype}")
    check_shape(name, tensor, shape, sizes)
    return tensor.to(torch.int64)


def per_clip(name: str, value: object, batch: int) -> torch.Tensor:
    """A scalar or (B,) value (fps, s_2D) broadcast to a (B,) float64 tensor, all > 0."""
    tensor = torch.as_tensor(value).detach().to(torch.float64)
    if tensor.ndim == 0:
        tensor = tensor.expand(batch)
    if tuple(tensor.shape) != (batch,):
        raise ValueError(f"{name} must be a scalar or have shape ({batch},), got {tuple(tensor.shape)}")
    if not bool((tensor > 0).all()) or not bool(torch.isfinite(tensor).all()):
        raise ValueError(f"{name} must be finite and > 0, got {tensor.tolist()}")
    return tensor


def check_shape(name: str, tensor: torch.Tensor, shape: Sequence[Dim],
                sizes: dict[str, int] | None = None) -> None:
    """Raise ``ValueError`` unless ``tensor`` has ``shape`` (see :func:`as_float`)."""
    sizes = {} if sizes is None else sizes
    want = "(" + ", ".join("*" if d is None else str(d) for d in shape) + ")"
    if tensor.ndim != len(shape):
        raise ValueError(f"{name} must have shape {want}, got {tuple(tensor.shape)}")
    for dim, got in zip(shape, tensor.shape):
        if isinstance(dim, str):
            expected = sizes.setdefault(dim, int(got))
            if expected != got:
                raise ValueError(
                    f"{name} must have shape {want} with {dim} = {expected}, got {tuple(tensor.shape)}")
        elif dim is not None and dim != got:
            raise ValueError(f"{name} must have shape {want}, got {tuple(tensor.shape)}")


def as_embeddings(name: str, value: object, ndim: int = 2) -> np.ndarray:
    """Embeddings as a finite float64 numpy array with ``ndim`` dimensions."""
    if isinstance(value, torch.Tensor):
        value = value.detach().cpu().numpy()
    array = np.asarray(value, dtype=np.float64)
    if array.ndim != ndim:
        raise ValueError(f"{name} must have {ndim} dimensions, got shape {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} contains NaN or inf")
    return array
