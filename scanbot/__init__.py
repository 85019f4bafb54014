"""scanbot: from a robot's 2D occupancy map to scan plans for panoramic RGB-D cameras."""

__version__ = "0.1.0"
