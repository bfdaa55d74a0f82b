"""Organized point clouds from the depth images of any recording (MCAP, ROS 1 bag, rosbag2).

:class:`RgbdCloudReader` is the :class:`~occlusion_cli.io.cloud_reader.CloudReader` whose cloud
topic is a depth image topic (:mod:`occlusion_cli.io.rgbd.streams` says which topics go with
it). Its clouds are like any other input's: organized (``shape = (height, width)``), in the
depth camera's optical frame (``frame_id`` of the depth image), ``stamp_ns`` the depth image's
header stamp, ``log_time_ns`` its log time, ``world_pose`` from tf at the stamp; colours and
per-point fields from the paired images. Topic, window, ``every``, ``skip_bad`` and the typed
errors work as for point-cloud topics (``every`` and the window count depth images).

**Pairing.** CameraInfo messages are collected in the first pass (with tf and odometry). A
depth image takes the CameraInfo nearest in stamp within the pair tolerance; when its topic
only ever publishes one calibration (the usual case, and the only one for a latched topic
recorded once), that calibration applies to every frame. Colour and field images are paired
while streaming: a depth image takes, of each partner topic, the image nearest in header stamp
within the tolerance; it waits for them at most the tolerance plus 1 s of log time (and at
most :data:`MAX_PENDING` depth images), so memory stays bounded by a few messages. A depth
image left without a partner is not made into a cloud (a cloud without its colour would
describe differently from its neighbours); it is counted in :attr:`RgbdCloudReader.unpaired`
and summarised in one warning at the end.

**Colour.** Read at the same pixel when the colour image is registered to the depth image
(same frame, size, calibration), else projected through the transform colour frame <- depth
frame (tf) and the colour CameraInfo (:func:`~occlusion_cli.io.rgbd.backproject.register_colors`;
points the colour camera does not see become NaN). Without that transform the reader refuses:
the error names both frames and how to read depth alone.
"""

from __future__ import annotations

import array
import bisect
import dataclasses
import logging
from collections import deque
from collections.abc import Iterator
from typing import Any

import numpy as np

from occlusion_cli.cloud import PointCloud
from occlusion_cli.errors import RecordingError
from occlusion_cli.io.cloud_reader import CloudMessage, CloudReader
from occlusion_cli.io.messages import (
    Channel,
    MessageSource,
    Problem,
    RawMessage,
    Schema,
    SkippedMessage,
)
from occlusion_cli.io.rgbd.backproject import backproject, register_colors
from occlusion_cli.io.rgbd.camera import CameraModel
from occlusion_cli.io.rgbd.images import compressed_pixels, depth_metres, image_pixels, to_rgb8
from occlusion_cli.io.rgbd.messages import (
    IMAGE,
    CameraInfoMessage,
    parse_camera_info,
    parse_compressed_image,
    parse_error_text,
    parse_image,
    parse_stamp,
)
from occlusion_cli.io.rgbd.streams import (
    DepthStream,
    ImageTopic,
    RgbdOptions,
    is_rectified,
    resolve_depth_stream,
)

log = logging.getLogger(__name__)

#: Depth images waiting for their partners at most (about 2 s at 30 Hz).
MAX_PENDING = 64
#: How long (log time) beyond the pair tolerance a depth image waits for its partners.
WAIT_NS = 1_000_000_000


class CameraInfoTrack:
    """The CameraInfo messages of one topic: its distinct calibrations (each a
    :class:`CameraModel`, or the reason it cannot be used) and the stamps they came at."""

    def __init__(self, topic: str, rectified: bool) -> None:
        self.topic, self.rectified = topic, rectified
        self.models: list[CameraModel | str] = []
        self._ids: dict[CameraInfoMessage, int] = {}
        self._stamps = array.array("q")
        self._which = array.array("l")
        self._sorted = True

    def __len__(self) -> int:
        return len(self._stamps)

    def add(self, info: CameraInfoMessage) -> None:
        key = dataclasses.replace(info, stamp_ns=0)
        k = self._ids.get(key)
        if k is None:
            try:
                model: CameraModel | str = CameraModel.from_camera_info(info, rectified=self.rectified)
            except ValueError as exc:
                model = str(exc)
            k = self._ids[key] = len(self.models)
            self.models.append(model)
        if self._stamps and info.stamp_ns < self._stamps[-1]:
            self._sorted = False
        self._stamps.append(info.stamp_ns)
        self._which.append(k)

    def at(self, stamp_ns: int, tolerance_ns: int) -> CameraModel | str | None:
        """The calibration for an image stamped ``stamp_ns`` (see the module doc), or None."""
        if len(self.models) <= 1:
            return self.models[0] if self.models else None
        if not self._sorted:
            order = sorted(range(len(self._stamps)), key=self._stamps.__getitem__)
            self._stamps = array.array("q", (self._stamps[i] for i in order))
            self._which = array.array("l", (self._which[i] for i in order))
            self._sorted = True
        k = bisect.bisect_left(self._stamps, stamp_ns)
        best = None
        for j in (k - 1, k):
            if 0 <= j < len(self._stamps) and abs(self._stamps[j] - stamp_ns) <= tolerance_ns:
                if best is None or abs(self._stamps[j] - stamp_ns) < abs(self._stamps[best] - stamp_ns):
                    best = j
        return None if best is None else self.models[self._which[best]]


@dataclasses.dataclass
class _Item:
    stamp_ns: int
    log_time_ns: int
    index: int
    frame_id: str
    data: bytes


class _Pairer:
    """Depth images matched to the nearest partner image of each role (see the module doc)."""

    def __init__(self, roles: list[str], tolerance_ns: int) -> None:
        self.roles, self.tolerance = roles, tolerance_ns
        self.pending: deque[_Item] = deque()
        self.buffers: dict[str, deque[_Item]] = {r: deque() for r in roles}
        self.latest: dict[str, int] = {}

    def add(self, role: str, item: _Item) -> None:
        if role == "depth":
            self.pending.append(item)
            return
        buffer = self.buffers[role]
        buffer.append(item)
        if len(buffer) > 4 * MAX_PENDING:
            buffer.popleft()
        self.latest[role] = max(self.latest.get(role, item.stamp_ns), item.stamp_ns)

    def ready(self, now_log_ns: int | None) -> Iterator[tuple[_Item, dict[str, _Item | None]]]:
        """Depth images whose partners are decided; ``now_log_ns`` None: the stream has ended."""
        while self.pending:
            d = self.pending[0]
            if now_log_ns is not None and len(self.pending) <= MAX_PENDING:
                undecided = any(self.latest.get(r, -(1 << 62)) <= d.stamp_ns + self.tolerance for r in self.roles)
                if undecided and now_log_ns <= d.log_time_ns + self.tolerance + WAIT_NS:
                    return
            self.pending.popleft()
            partners: dict[str, _Item | None] = {}
            for r in self.roles:
                buffer = self.buffers[r]
                near = [b for b in buffer if abs(b.stamp_ns - d.stamp_ns) <= self.tolerance]
                partners[r] = min(near, key=lambda b: (abs(b.stamp_ns - d.stamp_ns), b.log_time_ns)) if near else None
                while buffer and buffer[0].stamp_ns < d.stamp_ns - self.tolerance:
                    buffer.popleft()
            yield d, partners


class RgbdCloudReader(CloudReader):
    """Stream organized clouds from a depth image topic of ``source`` (see the module doc).

    ``depth_topic``: the depth image topic; ``rgbd``: :class:`RgbdOptions` (colour topic,
    CameraInfo topic, field images, pair tolerance); ``error_type``: the typed error of the
    container (MCAPError, BagError). The other options are :class:`CloudReader`'s.
    """

    def __init__(self, source: MessageSource, *, depth_topic: str, rgbd: RgbdOptions | None = None,
                 error_type: type[RecordingError] | None = None, **options: Any) -> None:
        if error_type is not None:
            self.error_type = error_type
        options.pop("topics", None)
        options.pop("types", None)
        super().__init__(source, topics=[depth_topic], **options)
        self.rgbd = rgbd or RgbdOptions()
        try:
            self.stream: DepthStream = resolve_depth_stream(source, depth_topic, self.rgbd)
        except ValueError as exc:
            source.close()
            raise self.error_type(self.path, str(exc)) from None
        for note in self.stream.notes:
            log.info("%s: %s", self.path, note)
        self.depth_topic = depth_topic
        #: Depth images left out for want of a partner image or CameraInfo.
        self.unpaired: list[SkippedMessage] = []
        #: CameraInfo messages that could not be parsed (their frames use another one, if any).
        self.camera_problems: list[SkippedMessage] = []
        self.tracks: dict[str, CameraInfoTrack] = {
            self.stream.camera_info_topic: CameraInfoTrack(self.stream.camera_info_topic, self.stream.rectified)}
        if self.stream.color is not None and self.stream.color_info_topic:
            self.tracks[self.stream.color_info_topic] = CameraInfoTrack(
                self.stream.color_info_topic, is_rectified(self.stream.color.topic))
        self._channels = {ch.topic: ch for ch in (source.channels() or {}).values()}
        self._registered_once = False

    # ---- topic choice ------------------------------------------------------------------

    def cloud_topics(self) -> list[str]:
        return [self.depth_topic]

    def use_single_cloud_topic(self) -> str | None:
        self.topics = [self.depth_topic]
        return self.depth_topic

    # ---- first pass: CameraInfo with the poses --------------------------------------------

    def _first_pass_wanted(self, channel: Channel, schema: Schema | None) -> bool:
        return channel.topic in self.tracks or super()._first_pass_wanted(channel, schema)

    def _first_pass_other(self, raw: RawMessage) -> bool:
        track = self.tracks.get(raw.channel.topic)
        if track is None:
            return False
        try:
            track.add(parse_camera_info(raw.data, raw.channel.message_encoding))
        except Exception as exc:
            problem = Problem(raw.channel.topic, raw.index, f"bad CameraInfo: {parse_error_text(exc)}")
            log.debug("%s: %s", self.path, problem.describe())
            self.camera_problems.append(problem.skipped())
        return True

    # ---- clouds ------------------------------------------------------------------------

    def messages(self) -> Iterator[CloudMessage]:
        """Organized clouds of the depth topic, in log-time order (see the module doc)."""
        self.load_poses()  # also collects the CameraInfo messages (and tf for the extrinsics)
        stream, tol = self.stream, self.rgbd.pair_tolerance_ns
        roles: dict[str, str] = {stream.depth.topic: "depth"}
        images: dict[str, ImageTopic] = {stream.depth.topic: stream.depth}
        if stream.color is not None:
            roles[stream.color.topic] = "color"
            images[stream.color.topic] = stream.color
        for name, im in stream.fields:
            roles[im.topic] = f"field:{name}"
            images[im.topic] = im
        pairer = _Pairer([r for r in roles.values() if r != "depth"], tol)
        margin = tol + WAIT_NS
        start = None if self.start_ns is None else self.start_ns - margin
        end = None if self.end_ns is None else self.end_ns + margin
        kept = total = 0
        for raw in self.source.iter_messages(lambda ch, sc: ch.topic in roles, start, end, self._bad):
            topic = raw.channel.topic
            role = roles[topic]
            if role == "depth":
                if (self.start_ns is not None and raw.log_time_ns < self.start_ns) or (
                        self.end_ns is not None and raw.log_time_ns >= self.end_ns):
                    continue
                n = kept
                kept += 1
                if n % self.every:
                    continue
                total += 1
            try:
                stamp, frame = parse_stamp(raw.data, raw.channel.message_encoding)
            except Exception as exc:
                self._bad(Problem(topic, raw.index, f"bad image message: {parse_error_text(exc)}"))
                continue
            pairer.add(role, _Item(stamp or raw.log_time_ns, raw.log_time_ns, raw.index, frame.lstrip("/"),
                                   bytes(raw.data)))
            for depth, partners in pairer.ready(raw.log_time_ns):
                msg = self._assemble(depth, partners, images)
                if msg is not None:
                    yield msg
        for depth, partners in pairer.ready(None):
            msg = self._assemble(depth, partners, images)
            if msg is not None:
                yield msg
        if self.unpaired:
            first = self.unpaired[0]
            log.warning("%s: %d of %d depth image(s) of %s made no cloud: %s", self.path, len(self.unpaired),
                        total, self.depth_topic, Problem(first.topic, first.index, first.reason).describe())
        self._warn_unusable_poses()

    def _unpaired(self, depth: _Item, reason: str) -> None:
        self.unpaired.append(SkippedMessage(self.depth_topic, depth.index, reason))

    def _pixels(self, item: _Item, image: ImageTopic, expect: tuple[int, int] | None) -> tuple[np.ndarray, str]:
        encoding = self._channels[image.topic].message_encoding
        if image.type == IMAGE:
            m = parse_image(memoryview(item.data), encoding)
            return image_pixels(m, expect), m.encoding
        return compressed_pixels(parse_compressed_image(memoryview(item.data), encoding), expect)

    def _assemble(self, d: _Item, partners: dict[str, _Item | None], images: dict[str, ImageTopic]) -> CloudMessage | None:
        stream, tol = self.stream, self.rgbd.pair_tolerance_ns
        model = self.tracks[stream.camera_info_topic].at(d.stamp_ns, tol)
        if model is None:
            what = "no CameraInfo" if not len(self.tracks[stream.camera_info_topic]) else f"no CameraInfo within {tol / 1e6:g} ms"
            self._unpaired(d, f"{what} on {stream.camera_info_topic}")
            return None
        if isinstance(model, str):  # the camera cannot be used at all: not a damaged message
            raise self.error_type(self.path, f"{stream.camera_info_topic}: {model}")
        try:
            pixels, encoding = self._pixels(d, stream.depth, (model.width, model.height))
            points = backproject(depth_metres(pixels, encoding), model)
        except Exception as exc:
            self._bad(Problem(self.depth_topic, d.index, f"bad depth image: {parse_error_text(exc)}"))
            return None
        colors = None
        if stream.color is not None:
            c = partners.get("color")
            if c is None:
                self._unpaired(d, f"no colour image on {stream.color.topic} within {tol / 1e6:g} ms")
                return None
            got = self._colors(d, c, model, points)
            if got is None:
                return None
            colors, seen = got
            points[~seen] = np.nan
        fields: dict[str, np.ndarray] = {}
        for name, im in stream.fields:
            f = partners.get(f"field:{name}")
            if f is None:
                self._unpaired(d, f"no {name} image on {im.topic} within {tol / 1e6:g} ms")
                return None
            try:
                values, _ = self._pixels(f, im, (model.width, model.height))
                if values.ndim != 2:
                    raise ValueError(f"a field image must have one channel, {im.topic} has {values.shape[2]}")
            except Exception as exc:
                self._bad(Problem(im.topic, f.index, f"bad {name} image: {parse_error_text(exc)}"))
                return None
            fields[name] = values.reshape(-1)
        cloud = PointCloud(points=points, colors=colors, fields=fields, shape=(model.height, model.width),
                           stamp_ns=d.stamp_ns, frame_id=d.frame_id, log_time_ns=d.log_time_ns)
        if self.read_poses and len(self.transforms):
            wp = self.world_pose_at(cloud.frame_id, cloud.stamp_ns)
            if wp is not None:
                cloud.world_pose = wp
        return CloudMessage(self.depth_topic, d.index, d.log_time_ns, cloud)

    def _colors(self, d: _Item, c: _Item, model: CameraModel, points: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        stream, tol = self.stream, self.rgbd.pair_tolerance_ns
        assert stream.color is not None
        color_topic = stream.color.topic
        color_model: CameraModel | None = None
        if stream.color_info_topic:
            found = self.tracks[stream.color_info_topic].at(c.stamp_ns, tol)
            if isinstance(found, str):
                raise self.error_type(self.path, f"{stream.color_info_topic}: {found}")
            color_model = found
        expect = None if color_model is None else (color_model.width, color_model.height)
        try:
            pixels, encoding = self._pixels(c, stream.color, expect)
            rgb = to_rgb8(pixels, encoding)
        except Exception as exc:
            self._bad(Problem(color_topic, c.index, f"bad colour image: {parse_error_text(exc)}"))
            return None
        h, w = rgb.shape[:2]
        same_frame = c.frame_id == d.frame_id
        n = len(points)
        if color_model is None or (same_frame and color_model.same_as(model)):
            if same_frame and (w, h) == (model.width, model.height):
                self._registered_once = True
                return rgb.reshape(-1, 3).copy(), np.ones(n, dtype=bool)
            why = "has no CameraInfo" if color_model is None else "differs in size"
            raise self.error_type(self.path, f"colour {color_topic} ({w}x{h}, frame {c.frame_id or '-'}) {why} and is not "
                                  f"registered to depth {self.depth_topic} ({model.width}x{model.height}, frame "
                                  f"{d.frame_id or '-'}); {_DEPTH_ALONE}")
        t = np.eye(4) if same_frame else (
            self.transforms.lookup(c.frame_id, d.frame_id, d.stamp_ns, self.tf_tolerance_ns) if len(self.transforms) else None)
        if t is None:
            if self._registered_once:
                self._unpaired(d, f"no transform {c.frame_id} <- {d.frame_id} at the depth image's stamp")
                return None
            raise self.error_type(
                self.path, f"colour {color_topic} (frame {c.frame_id or '-'}) is not registered to depth {self.depth_topic} "
                f"(frame {d.frame_id or '-'}: frames or calibrations differ) and the recording has no transform "
                f"between the two frames (tf); {_DEPTH_ALONE}")
        self._registered_once = True
        return register_colors(points, rgb, color_model, t)


_DEPTH_ALONE = ("record registered depth (depth_registered, aligned_depth_to_color) or the tf between the cameras, "
                "or read depth alone (--color-topic none)")


__all__ = ["MAX_PENDING", "CameraInfoTrack", "RgbdCloudReader"]
