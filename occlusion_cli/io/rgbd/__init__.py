"""Depth and colour images to organized point clouds, from any recording container.

- :mod:`.messages`: Image, CompressedImage and CameraInfo parsed with bounds checks (ROS 1, CDR);
- :mod:`.images`: their pixels (raw encodings, PNG / JPEG, ``compressedDepth``);
- :mod:`.camera`: :class:`CameraModel`, the pinhole camera of a CameraInfo with distortion undone;
- :mod:`.backproject`: depth to organized points, colour registered to them;
- :mod:`.streams`: which topics make one camera's clouds (:class:`RgbdOptions`, :class:`DepthStream`);
- :mod:`.reader`: :class:`RgbdCloudReader`, the cloud reader over a depth image topic (pairing by stamp).
"""

from __future__ import annotations

from occlusion_cli.io.rgbd.streams import AUTO, DEFAULT_PAIR_TOLERANCE_NS, RgbdOptions

__all__ = ["AUTO", "DEFAULT_PAIR_TOLERANCE_NS", "RgbdOptions"]
