"""Typed errors raised by every layer of occlude.

The library never prints or exits: it raises one of these, and the CLI turns it into one line
on stderr and a non-zero exit code. Messages name the file (or topic, or segment) and say what
is wrong, so that the line alone is enough to act on.
"""

from __future__ import annotations

import os


class OccludeError(Exception):
    """Base of every error occlude raises on purpose."""


class InputError(OccludeError):
    """A file the user named cannot be used: missing, malformed, or of the wrong kind.

    ``path`` is kept so that callers (batch jobs, --skip-bad) can report it separately.
    """

    def __init__(self, path: str | os.PathLike[str] | None, problem: str) -> None:
        self.path = None if path is None else os.fspath(path)
        self.problem = problem
        super().__init__(problem if self.path is None else f"{self.path}: {problem}")


class PCDError(InputError):
    """A PCD file is malformed (bad header, truncated data, corrupt compression, ...)."""


class RecordingError(InputError):
    """A recording (MCAP file, ROS 1 bag, rosbag2 folder) or one of its messages cannot be read."""


class MCAPError(RecordingError):
    """An MCAP recording or one of its messages cannot be decoded."""


class BagError(RecordingError):
    """A ROS 1 bag or a rosbag2 folder (or one of its messages) cannot be read."""


class PosesError(InputError):
    """A poses table is malformed or does not match the frames it should describe."""


class ConfigError(OccludeError):
    """A configuration value (TOML file or flag) is invalid."""


class MissingFieldError(OccludeError):
    """A per-point field the operation needs is not in the cloud."""


class SegmentationError(OccludeError):
    """Segmentation cannot run on the given cloud with the given parameters."""


class DescriptorError(OccludeError):
    """A covariance descriptor cannot be formed."""


class SegmentTooSmallError(DescriptorError):
    """A segment has too few valid points to describe."""


class ModelFileError(OccludeError):
    """A model file is unreadable, of another format version, or mismatched."""


class DatasetError(InputError):
    """A training or evaluation dataset is laid out wrongly or is empty."""


class MotionError(OccludeError):
    """The aiming-point law or a closed-loop simulation cannot run (no object points, bad
    parameters, a camera mount that cannot see the circled objects)."""


class BatchError(OccludeError):
    """A batch run cannot start or continue: its output folder is locked, holds results of
    another configuration, or the processing chain it needs is not available."""
