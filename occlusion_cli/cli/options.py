"""Options shared by several subcommands, defined once so that their names, defaults, units and
help texts agree everywhere (and a `--config` table works the same for each command)."""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any

import click

from occlusion_cli.errors import ConfigError
from occlusion_cli.segment.params import SegmentParams

_D = SegmentParams()

# (option declaration, SegmentParams field, click keyword arguments)
_SEGMENT_OPTIONS: list[tuple[tuple[str, ...], str, dict[str, Any]]] = [
    (("--min-range",), "min_range_m", dict(
        type=click.FloatRange(min=0), default=_D.min_range_m,
        help="Near limit of the crop along the sensor's optical axis (z), metres. 0.8 is the "
        "Xtion's near limit; tabletop scenes closer than that need 0.")),
    (("--max-range",), "max_range_m", dict(
        type=click.FloatRange(min=0, min_open=True), default=_D.max_range_m,
        help="Far limit of the crop along the optical axis, metres.")),
    (("--voxel",), "voxel_m", dict(
        type=click.FloatRange(min=0, min_open=True), default=None,
        help="Voxel-grid side in metres before plane fit and clustering (default: none). "
        "Every input point takes its voxel's label.")),
    (("--plane/--no-plane", "remove_plane"), "remove_plane", dict(
        default=_D.remove_plane,
        help="Remove the dominant plane (table, floor) by RANSAC before clustering.")),
    (("--plane-distance",), "plane_distance_m", dict(
        type=click.FloatRange(min=0, min_open=True), default=_D.plane_distance_m,
        help="RANSAC inlier threshold: distance to the plane, metres (strict).")),
    (("--plane-iterations",), "plane_iterations", dict(
        type=click.IntRange(min=1), default=_D.plane_iterations, help="RANSAC hypotheses (count).")),
    (("--seed",), "seed", dict(
        type=click.IntRange(min=0), default=_D.seed,
        help="RANSAC random seed; the same seed gives the same result.")),
    (("--tolerance",), "tolerance_m", dict(
        type=click.FloatRange(min=0, min_open=True), default=_D.tolerance_m,
        help="Clustering tolerance, metres: neighbours are strictly closer than this "
        "(as PCL's radius search).")),
    (("--min-size",), "min_cluster_size", dict(
        type=click.IntRange(min=1), default=_D.min_cluster_size,
        help="Smallest cluster kept, in input points.")),
    (("--max-size",), "max_cluster_size", dict(
        type=click.IntRange(min=0), default=_D.max_cluster_size or 0,
        help="Largest cluster kept, in input points (0 = no limit).")),
]


def _param_name(decls: tuple[str, ...]) -> str:
    if len(decls) == 2:  # explicit name, as in ("--plane/--no-plane", "remove_plane")
        return decls[1]
    return decls[0].lstrip("-").replace("-", "_")


def segment_options(command: Callable[..., Any]) -> Callable[..., Any]:
    """Add the segmentation options to a command and hand it one ``segment_params`` argument
    (a checked :class:`SegmentParams`) instead of ten loose values."""
    names = [(_param_name(decls), field) for decls, field, _ in _SEGMENT_OPTIONS]

    @functools.wraps(command)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        values = {field: kwargs.pop(name) for name, field in names}
        if values["max_cluster_size"] == 0:
            values["max_cluster_size"] = None
        try:
            kwargs["segment_params"] = SegmentParams(**values)
        except ConfigError as exc:
            raise click.UsageError(str(exc)) from None
        return command(*args, **kwargs)

    for decls, _, kwargs in reversed(_SEGMENT_OPTIONS):
        wrapper = click.option(*decls, show_default=True, **kwargs)(wrapper)
    return wrapper
