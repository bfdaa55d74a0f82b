"""What the results MCAP shows of the tracks and of the law, frame by frame.

Entities are placed in the cloud's own frame (the camera), moved there from the world with the
frame's pose, so that they sit on the cloud in Foxglove whether or not the recording's tf tree
is open beside it:

- :func:`track_overlays`: one box per object track (its footprint cells and the height its
  views reached), labelled with the fused class, confidence and views so far;
- :func:`aiming_overlay`: the aiming circle, centroid and aiming point the law computes from the
  frame's segmented points (:class:`~occlusion_cli.motion.replay.CameraFrameAimer`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from occlusion_cli.track.observe import cell_centres
from occlusion_cli.track.tracker import VIEW_POINTS_KEPT

if TYPE_CHECKING:
    from occlusion_cli.cloud import PointCloud
    from occlusion_cli.io.mcap.writer import AimingOverlay, TrackOverlay
    from occlusion_cli.track.recording import RecordingTracker


def _to_cloud(cloud: PointCloud, world_frame: np.ndarray) -> np.ndarray:
    """cloud <- world (4, 4) for a frame whose world <- cloud is ``world_frame``."""
    return np.linalg.inv(world_frame)


def track_overlays(fuser: RecordingTracker, cloud: PointCloud, world_frame: np.ndarray) -> list[TrackOverlay]:
    """A :class:`~occlusion_cli.io.mcap.writer.TrackOverlay` per track the recording tracker
    reports (tentative ones too), in ``cloud``'s frame; ``world_frame`` (4, 4): world <- cloud."""
    from occlusion_cli.io.mcap.writer import TrackOverlay
    from occlusion_cli.io.transforms import matrix_to_quaternion

    cell = fuser.settings.tracker.cell_m
    to_cloud = _to_cloud(cloud, world_frame)
    quaternion = matrix_to_quaternion(to_cloud[:3, :3])
    summaries = {s.track_id: s for s in fuser.objects(include_tentative=True)}
    out = []
    for track in fuser.tracker.objects(include_tentative=True):
        if not track.cells:
            continue
        centres = cell_centres(np.fromiter(track.cells, np.int64, len(track.cells)), cell)
        lo, hi = centres.min(axis=0) - cell / 2, centres.max(axis=0) + cell / 2
        latest = track.views[-VIEW_POINTS_KEPT:]  # the views that keep their points
        recent = [v.observation.points for v in latest if v.role != "merge"] or [v.observation.points for v in latest]
        z = np.concatenate(recent)[:, 2]
        centre_world = np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, (z.min() + z.max()) / 2])
        s = summaries[track.track_id]
        out.append(TrackOverlay(
            track_id=track.track_id, center=tuple(to_cloud[:3, :3] @ centre_world + to_cloud[:3, 3]),
            size=(float(hi[0] - lo[0]), float(hi[1] - lo[1]), float(z.max() - z.min())),
            label=s.label, confidence=None if not np.isfinite(s.confidence) else float(s.confidence),
            views=s.views, orientation=quaternion,
        ))
    return out


def aiming_overlay(decision: Any, cloud: PointCloud, world_frame: np.ndarray) -> AimingOverlay | None:
    """The law's circle (radius r about C, on the ground z = 0), C and A in ``cloud``'s frame;
    None when the law had nothing to aim at."""
    from occlusion_cli.io.mcap.writer import AimingOverlay

    if decision.law is None:
        return None
    to_cloud = _to_cloud(cloud, world_frame)

    def place(xy: np.ndarray) -> tuple[float, ...]:
        return tuple(to_cloud[:3, :3] @ np.array([xy[0], xy[1], 0.0]) + to_cloud[:3, 3])

    return AimingOverlay(center=place(decision.centroid_world), radius_m=float(decision.law.r),
                         aiming_point=place(decision.aim_world), normal=tuple(to_cloud[:3, :3] @ [0.0, 0.0, 1.0]))


def recording_aimer(recording: Any) -> Any:
    """A :class:`~occlusion_cli.motion.replay.CameraFrameAimer` with the recording's own law,
    mount and on-lost rule (run.json beside the frames, the MCAP's metadata), else the
    defaults (a recording whose settings cannot be read falls back to them too: the circle is
    a view, not a measurement)."""
    from pathlib import Path

    from occlusion_cli.errors import OccludeError
    from occlusion_cli.motion.recording import load_run_settings, mcap_run_settings
    from occlusion_cli.motion.replay import CameraFrameAimer

    path = Path(recording)
    try:
        found = load_run_settings(path) if path.is_dir() else mcap_run_settings(path)
    except OccludeError:
        found = {}
    return CameraFrameAimer(found.get("params"), found.get("mount"), str(found.get("on_lost") or "memory"))  # type: ignore[arg-type]


def frame_overlays(fuser: RecordingTracker, aimer: Any, cloud: PointCloud, found: Any,
                   assigned: dict[int, list[tuple[int, str]]]) -> dict[str, Any]:
    """The keyword arguments of :meth:`~occlusion_cli.io.mcap.writer.ResultMCAPWriter.write_frame`
    for one tracked frame: ``tracks``, ``segment_tracks`` and (frames with a world pose) ``aiming``."""
    world = fuser.frame_to_world(cloud)
    out: dict[str, Any] = {
        "tracks": track_overlays(fuser, cloud, world),
        "segment_tracks": {seg: ",".join(str(t) for t, _ in links) for seg, links in assigned.items() if links},
    }
    if cloud.world_pose is not None and aimer is not None:
        objects = cloud.points[(found.segmentation.labels >= 0) & cloud.finite_mask()]
        _pose, decision = aimer.step(np.asarray(objects, dtype=np.float64), cloud.world_pose)
        out["aiming"] = aiming_overlay(decision, cloud, world)
    return out

