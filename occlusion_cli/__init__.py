"""occlude: offline analysis of point clouds logged by mobile robots."""

__version__ = "0.1.0"
