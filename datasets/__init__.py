"""Motion data: skeleton, rotations, the MotionClip model, dataset loaders and shards."""

from sketch2colab.datasets.motion import MotionClip, ObjectAsset

__all__ = ["MotionClip", "ObjectAsset"]
