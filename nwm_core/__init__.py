"""nwm_core: a navigation world model in pure PyTorch (no ROS imports anywhere in this package)."""

__version__ = "0.1.0"
