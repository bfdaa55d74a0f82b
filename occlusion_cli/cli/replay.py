"""`occlude replay-trajectory RUN`: recompute the aiming-point law on a recording, compare it with
the logged commands, and re-simulate the closed loop with other settings (what-if)."""

from __future__ import annotations

import math
from pathlib import Path

import click

from occlusion_cli.cli.options import FINITE_FLOAT, rgbd_options


def _frame_list(text: str | None) -> list[int] | None:
    if text is None:
        return None
    try:
        values = [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise click.BadParameter(f"expected comma-separated frame indices, got {text!r}", param_hint="--frames") from None
    if not values or min(values) < 0:
        raise click.BadParameter("frame indices must be >= 0", param_hint="--frames")
    return values


def _positive(ctx: click.Context, param: click.Parameter, value: float | None) -> float | None:
    if value is not None and not (math.isfinite(value) and value > 0):
        raise click.BadParameter(f"must be a number > 0, got {value}")
    return value


def _non_negative(ctx: click.Context, param: click.Parameter, value: float | None) -> float | None:
    if value is not None and not (math.isfinite(value) and value >= 0):
        raise click.BadParameter(f"must be a number >= 0, got {value}")
    return value


TABLE_COLUMNS = (
    "index", "frame", "stamp_ns", "x", "y", "yaw", "object_points", "status", "method",
    "centroid_x", "centroid_y", "aim_x", "aim_y", "r_m", "d_cr_m", "theta_rad", "inside",
    "v", "omega", "v_logged", "omega_logged", "v_error", "omega_error",
    "whatif_x", "whatif_y", "whatif_yaw", "whatif_v", "whatif_omega", "whatif_status",
)


@click.command("replay-trajectory")
@click.argument("run", type=click.Path(exists=True, path_type=Path))
@click.option("--poses", "poses_name", default="poses.csv", show_default=True, help="Poses table inside RUN.")
@click.option("--points-frame", type=click.Choice(["camera", "robot", "world"]), default=None,
              help="Frame the points are given in (camera = optical frame: z forward, x right, y down) "
              "[camera; MCAP: moved into the robot frame through tf when the chain resolves].")
@click.option("--topic", default=None, help="Recordings: the cloud topic, point clouds or depth images [the only one].")
@click.option("--base-frame", default="base_link", show_default=True, help="Recordings: the robot's tf frame.")
@click.option("--world-frame", default=None, help="Recordings: the world tf frame [root of the base frame's tree].")
@click.option("--tf-tolerance", type=FINITE_FLOAT, default=0.0, show_default=True, callback=_non_negative,
              help="MCAP: how far (s) before the first / after the last pose sample a frame may use it.")
@click.option("--objects", "method", type=click.Choice(["auto", "cluster", "label", "height", "all"]), default="auto",
              show_default=True, help="Object points: auto = `cluster` field >= 0, else `label` > --background-label, "
              "else height: range crop + points above the ground plane.")
@click.option("--background-label", type=int, default=0, show_default=True, help="Labels <= this are background.")
@click.option("--min-range", type=FINITE_FLOAT, default=0.8, show_default=True, callback=_non_negative, help="Depth crop (m), height method.")
@click.option("--max-range", type=FINITE_FLOAT, default=3.5, show_default=True, callback=_positive, help="Depth crop (m), height method.")
@click.option("--min-height", type=FINITE_FLOAT, default=0.02, show_default=True, help="Height above the ground (m), height method.")
@click.option("--camera-yaw-deg", type=FINITE_FLOAT, default=None, help="Camera yaw in the robot frame [run.json or 90].")
@click.option("--camera-height", type=FINITE_FLOAT, default=None, help="Camera height above the ground, m [run.json or 0.3].")
@click.option("--camera-pitch-deg", type=FINITE_FLOAT, default=None, help="Camera pitch, positive down [run.json or 0].")
@click.option("--k-v", type=FINITE_FLOAT, default=None, callback=_non_negative, help="What-if: K_v (1/s).")
@click.option("--k-w", type=FINITE_FLOAT, default=None, callback=_non_negative, help="What-if: K_w (1/s).")
@click.option("--d0", type=FINITE_FLOAT, default=None, callback=_non_negative, help="What-if: d_0 (m).")
@click.option("--r0", type=FINITE_FLOAT, default=None, callback=_positive, help="What-if: r_0 (m).")
@click.option("--v-max", type=FINITE_FLOAT, default=None, callback=_positive, help="What-if: speed limit (m/s).")
@click.option("--w-max", type=FINITE_FLOAT, default=None, callback=_positive, help="What-if: turn-rate limit (rad/s).")
@click.option("--mode", type=click.Choice(["lookahead", "literal"]), default=None, help="What-if: law mode.")
@click.option("--direction", type=click.Choice(["ccw", "cw"]), default=None, help="What-if: circling direction.")
@click.option("--what-if", "force_what_if", is_flag=True, help="Re-simulate even without changed parameters.")
@click.option("--fov/--no-fov", default=True, show_default=True,
              help="What-if: feed the law only what the camera sees (58x45 deg, 0.8-3.5 m).")
@click.option("--on-lost", type=click.Choice(["memory", "hold", "stop"]), default=None,
              help="When a frame has no object points [run.json or memory].")
@click.option("--band", type=FINITE_FLOAT, default=0.05, show_default=True, callback=_positive, help="Band around the circle (m) for time-to-band.")
@click.option("--table", "table_path", type=click.Path(dir_okay=False, path_type=Path), default=None, help="Write the per-step table here: CSV, or Parquet when the name ends in .parquet.")
@click.option("--figures", "figures_dir", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="Write top-down figures (one per --frames frame, plus trajectories.png) here.")
@click.option("--frames", "frames_text", default=None, help="Frame indices to draw, e.g. 0,10,20 [first, middle, last].")
@rgbd_options
@click.option("--overwrite", is_flag=True, help="Replace existing output files.")
def replay_trajectory(run: Path, poses_name: str, points_frame: str | None, topic: str | None, base_frame: str,
                      world_frame: str | None, tf_tolerance: float, method: str, background_label: int,
                      min_range: float, max_range: float, min_height: float, camera_yaw_deg: float | None,
                      camera_height: float | None, camera_pitch_deg: float | None, k_v: float | None,
                      k_w: float | None, d0: float | None, r0: float | None, v_max: float | None,
                      w_max: float | None, mode: str | None, direction: str | None, force_what_if: bool,
                      fov: bool, on_lost: str | None, band: float, table_path: Path | None,
                      figures_dir: Path | None, frames_text: str | None, rgbd: object, overwrite: bool) -> None:
    """Replay RUN (a folder of PCD frames + poses.csv, or a recording: .mcap, ROS 1 .bag,
    rosbag2 folder or .db3) through the aiming-point law.

    For every frame the object points give C, r, A and (V, omega), compared with the logged
    commands (poses.csv columns v, omega; MCAP: the last Twist / TwistStamped published from the
    frame's stamp up to the next frame's). The law parameters and camera mount of the recording
    come from RUN/run.json when present (MCAP: metadata record `occlude`, else the .json of the
    same name beside it; the mount else from tf), else the defaults; --camera-* flags win. Any of --k-v --k-w --d0 --r0 --v-max
    --w-max --mode --direction re-simulates the closed loop around the recorded objects from the
    recorded start pose (what-if). JSON summary on stdout.
    """
    import dataclasses
    import logging

    import numpy as np

    from occlusion_cli.cli.output import echo_json
    from occlusion_cli.motion.frames import CameraMount
    from occlusion_cli.motion.law import AimingParams, direction_for_mount
    from occlusion_cli.motion.metrics import circling_metrics
    from occlusion_cli.motion.recording import (
        MCAPRun,
        load_run_settings,
        mcap_run_settings,
        open_run,
    )
    from occlusion_cli.motion.replay import (
        ObjectSelection,
        accumulate_objects,
        command_errors,
        reference_circle,
        replay_frames,
        what_if,
    )
    from occlusion_cli.motion.visibility import FieldOfView

    log = logging.getLogger("occlude.replay")
    if min_range >= max_range:
        raise click.BadParameter("--min-range must be below --max-range", param_hint="--min-range")
    wanted = _frame_list(frames_text)
    outputs = [p for p in [table_path] if p is not None]
    if not overwrite:
        for p in outputs:
            if p.exists():
                raise click.UsageError(f"{p} exists (use --overwrite to replace it)")

    from occlusion_cli.io.frames import RECORDING_KINDS, input_kind

    is_mcap = input_kind(run) in RECORDING_KINDS  # any recording, not only MCAP
    if not is_mcap and (topic is not None or world_frame is not None):
        raise click.UsageError("--topic / --world-frame apply to recordings (MCAP, ROS bags) only")
    mcap_run = None
    mount_source = "default"
    if is_mcap:
        # Explicit --points-frame / --camera-* say how the clouds sit: then tf does not place them.
        explicit = points_frame is not None or any(
            v is not None for v in (camera_yaw_deg, camera_height, camera_pitch_deg))
        mcap_run = open_run(run, topic=topic, base_frame=base_frame, world_frame=world_frame,
                            tf_tolerance_ns=int(round(tf_tolerance * 1e9)), use_tf_for_points=not explicit,
                            rgbd=rgbd)
        settings = mcap_run_settings(run)
    else:
        settings = load_run_settings(run) if run.is_dir() else {}
    params: AimingParams = settings.get("params", AimingParams())  # type: ignore[assignment]
    mount: CameraMount
    if "mount" in settings:
        mount, mount_source = settings["mount"], "settings"  # type: ignore[assignment]
    elif isinstance(mcap_run, MCAPRun) and mcap_run.mount is not None:
        mount, mount_source = mcap_run.mount, "tf"
    else:
        mount = CameraMount()
    mount_changes: dict[str, float] = {}
    if camera_yaw_deg is not None:
        mount_changes["yaw_rad"] = math.radians(camera_yaw_deg)
    if camera_height is not None:
        mount_changes["height_m"] = camera_height
    if camera_pitch_deg is not None:
        mount_changes["pitch_rad"] = math.radians(camera_pitch_deg)
    if mount_changes:
        mount = dataclasses.replace(mount, **mount_changes)  # type: ignore[arg-type]
        mount_source = "flags"
    lost_rule = on_lost or str(settings.get("on_lost", "memory"))
    selection = ObjectSelection(method=method, background_label=background_label, min_range_m=min_range,
                                max_range_m=max_range, min_height_m=min_height)

    frames = mcap_run if mcap_run is not None else open_run(run, poses_name)
    steps = list(replay_frames(frames, params, mount, selection=selection, points_frame=points_frame or "camera",
                               on_lost=lost_rule))
    log.info("replayed %d frames of %s", len(steps), run)

    changes = {name: value for name, value in (("k_v", k_v), ("k_w", k_w), ("d0_m", d0), ("r0_m", r0),
                                               ("v_max_mps", v_max), ("w_max_rps", w_max), ("mode", mode))
               if value is not None}
    if direction is not None:
        changes["direction"] = 1 if direction == "ccw" else -1
    whatif_params = params.replace(**changes) if changes else params
    sim = None
    if changes or force_what_if:
        if direction_for_mount(mount.yaw_rad) != whatif_params.direction:
            log.warning("the circling direction turns the camera away from the objects (mount yaw %.0f deg)",
                        math.degrees(mount.yaw_rad))
        sim = what_if(steps, whatif_params, mount, fov=FieldOfView() if fov else None, on_lost=lost_rule)

    have_objects = any(len(s.object_points_world) for s in steps)
    objects = accumulate_objects(steps) if have_objects else np.empty((0, 3))
    poses = np.array([s.pose for s in steps])
    stamps = np.array([s.stamp_ns for s in steps], dtype=np.int64)
    summary: dict[str, object] = {
        "run": str(run),
        "frames": len(steps),
        "object_selection": sorted({s.method for s in steps}),
        "frames_without_objects": int(sum(s.n_points == 0 for s in steps)),
        "mount": dataclasses.asdict(mount),
        "mount_source": mount_source,
        "params": dataclasses.asdict(params),
        "on_lost": lost_rule,
        "commands": command_errors(steps),
        "recorded": None,
        "what_if": None,
    }
    if isinstance(mcap_run, MCAPRun):
        summary["mcap"] = {"topic": mcap_run.topic, "base_frame": mcap_run.base_frame,
                           "world_frame": mcap_run.world_frame, "cloud_frame": mcap_run.cloud_frame,
                           "frames_without_pose": mcap_run.skipped_no_pose}
    if have_objects:
        centre, radius, _ = reference_circle(objects, params)
        summary["recorded"] = circling_metrics(poses, stamps, centre, radius, objects[:, :2], band)
    if sim is not None:
        centre_w, radius_w, _ = reference_circle(objects, whatif_params)
        metrics = circling_metrics(sim.poses, sim.stamps_ns, centre_w, radius_w, objects[:, :2], band)
        summary["what_if"] = {"params": dataclasses.asdict(whatif_params), "fov": fov, **metrics}

    if table_path is not None:
        _write_table(table_path, steps, sim)
        summary["table"] = str(table_path)
    if figures_dir is not None:
        summary["figures"] = _write_figures(figures_dir, steps, sim, objects, params, whatif_params, mount,
                                            wanted, overwrite)
    echo_json(summary)



def _write_table(path: Path, steps: list, sim) -> None:
    from occlusion_cli.io.text import write_table

    rows = []
    for i, s in enumerate(steps):
        row = [s.index, s.name, s.stamp_ns, *map(float, s.pose), s.n_points, s.status, s.method,
               *map(float, s.centroid_world), *map(float, s.aim_world), float(s.r_m), float(s.d_cr_m),
               float(s.theta_rad), int(s.inside), s.v, s.omega, s.v_logged, s.omega_logged,
               float(s.v_error), float(s.omega_error)]
        if sim is not None:
            rec = sim.records[i]
            row += [*map(float, rec.pose), float(rec.v), float(rec.omega), rec.status]
        else:
            row += [math.nan] * 5 + [""]
        rows.append(row)
    write_table(path, TABLE_COLUMNS, rows)


def _write_figures(folder: Path, steps: list, sim, objects, params, whatif_params, mount, wanted, overwrite) -> list[str]:
    import numpy as np

    from occlusion_cli.io.atomic import make_output_dir
    from occlusion_cli.motion.frames import robot_xy_to_world
    from occlusion_cli.motion.replay import reference_circle
    from occlusion_cli.viz.topdown import plot_aim, plot_trajectories

    n = len(steps)
    indices = wanted if wanted is not None else sorted({0, n // 2, n - 1})
    bad = [i for i in indices if i >= n]
    if bad:
        raise click.BadParameter(f"frame index {bad[0]} is out of range (the run has {n} frames)", param_hint="--frames")
    targets = [folder / f"frame_{i:06d}.png" for i in indices] + [folder / "trajectories.png"]
    if not overwrite:
        for p in targets:
            if p.exists():
                raise click.UsageError(f"{p} exists (use --overwrite to replace it)")
    make_output_dir(folder)  # only once the request is known to be good: no empty folder left
    written = []
    for i, path in zip(indices, targets[:-1], strict=True):
        s = steps[i]
        pts_world = s.object_points_world
        if not len(pts_world) or s.law is None:
            continue  # nothing to draw for a frame without objects
        hull_w = robot_xy_to_world(s.law.hull, s.pose)
        plot_aim(path, s.pose, pts_world[:, :2], s.centroid_world, s.r_m, s.aim_world, hull_w,
                 camera_yaw_rad=mount.yaw_rad,
                 title=f"frame {i} ({s.name}): V = {s.v:.3f} m/s, omega = {s.omega:.3f} rad/s")
        written.append(str(path))
    if len(objects):
        centre, radius, _ = reference_circle(objects, whatif_params if sim is not None else params)
        paths = [("recorded", np.array([s.pose for s in steps]))]
        if sim is not None:
            paths.append(("what-if", sim.poses))
        plot_trajectories(targets[-1], paths, objects[:, :2], centre, radius, title="recorded vs what-if")
        written.append(str(targets[-1]))
    return written
