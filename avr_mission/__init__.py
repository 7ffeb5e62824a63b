"""avr-mission: adaptive view planning for aerial 3D reconstruction, flown by PX4."""

__version__ = "0.1.0"
