"""Motion data: skeleton, rotations, the MotionClip model, dataset loaders and shards."""

from sketch2colab.datasets.motion import MotionClip, ObjectAsset
from sketch2colab.datasets.motion_shards import load_motion_folder

__all__ = ["MotionClip", "ObjectAsset", "load_motion_folder"]
