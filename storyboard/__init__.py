"""Motion -> storyboard conditions (Supp. S4.1) and rendering for people."""

from sketch2colab.storyboard.camera import CameraConfig, fit_camera_to_clip
from sketch2colab.storyboard.shards import load_storyboard_folder
from sketch2colab.storyboard.synthesize import StoryboardConfig, synthesize_storyboard
from sketch2colab.storyboard.types import Camera, Event, Storyboard, Trajectory
