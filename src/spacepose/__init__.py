"""spacepose: motion-aware monocular 6-DoF spacecraft pose estimation from image sequences."""

__version__ = "0.1.0"
