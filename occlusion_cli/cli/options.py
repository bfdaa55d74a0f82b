"""Options shared by several subcommands, defined once so that their names, defaults, units and
help texts agree everywhere (and a `--config` table works the same for each command), and the
checks of output paths that every writing command makes before it starts."""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import click

from occlusion_cli.errors import ConfigError
from occlusion_cli.features.normal_names import (
    DEFAULT_CENTRE_STEP_PX,
    DEFAULT_NORMAL_METHOD,
    DEFAULT_SAMPLE_HALF_PX,
    DEFAULT_SHARE_WITHIN_M,
    NORMAL_METHODS,
)
from occlusion_cli.segment.methods import (
    AUTO,
    AUTO_ORGANIZED,
    AUTO_UNORGANIZED,
    get_method,
    method_names,
)
from occlusion_cli.segment.params import PLANE_METHODS, PLANE_SELECTIONS, SegmentParams


class FiniteFloatRange(click.FloatRange):
    """click's FloatRange, refusing nan and inf (which pass its comparisons silently)."""

    def convert(self, value: Any, param: click.Parameter | None, ctx: click.Context | None) -> Any:
        result = super().convert(value, param, ctx)
        if not math.isfinite(result):
            self.fail(f"{value!r} is not a finite number", param, ctx)
        return result


# Every float option of every command uses one of these types.
FINITE_FLOAT = FiniteFloatRange()

_D = SegmentParams()

# (option declaration, SegmentParams field, click keyword arguments)
_SEGMENT_OPTIONS: list[tuple[tuple[str, ...], str, dict[str, Any]]] = [
    (("--min-range",), "min_range_m", dict(
        type=FiniteFloatRange(min=0), default=_D.min_range_m,
        help="Near limit of the crop along the sensor's optical axis (z), metres. 0.8 is the "
        "Xtion's near limit; tabletop scenes closer than that need 0.")),
    (("--max-range",), "max_range_m", dict(
        type=FiniteFloatRange(min=0, min_open=True), default=_D.max_range_m,
        help="Far limit of the crop along the optical axis, metres.")),
    (("--voxel",), "voxel_m", dict(
        type=FiniteFloatRange(min=0, min_open=True), default=None,
        help="Voxel-grid side in metres before plane fit and clustering (default: none). "
        "Every input point takes its voxel's label.")),
    (("--plane/--no-plane", "remove_plane"), "remove_plane", dict(
        default=_D.remove_plane,
        help="Remove the dominant plane (table, floor) by RANSAC before clustering.")),
    (("--plane-distance",), "plane_distance_m", dict(
        type=FiniteFloatRange(min=0, min_open=True), default=_D.plane_distance_m,
        help="RANSAC inlier threshold: distance to the plane, metres (strict).")),
    (("--plane-iterations",), "plane_iterations", dict(
        type=click.IntRange(min=1), default=_D.plane_iterations, help="RANSAC hypotheses (count).")),
    (("--plane-method",), "plane_method", dict(
        type=click.Choice(list(PLANE_METHODS)), default=_D.plane_method,
        help="lean: hypotheses scored on a 5,000-point sample, refined on all points (fast); "
        "ransac: every hypothesis scored on 10,000 points (the exact reference).")),
    (("--plane-selection",), "plane_selection", dict(
        type=click.Choice(list(PLANE_SELECTIONS)), default=_D.plane_selection,
        help="Which plane is the support. dominant: the largest plane, its inliers removed "
        "(PCL, CORE); support: the largest plane with nothing beneath it, removed with "
        "everything beneath it and a depth-noise margin above it (finds the table when boxes "
        "fill the view, keeps object parts just above it).")),
    (("--seed",), "seed", dict(
        type=click.IntRange(min=0), default=_D.seed,
        help="RANSAC random seed; the same seed gives the same result.")),
    (("--tolerance",), "tolerance_m", dict(
        type=FiniteFloatRange(min=0, min_open=True), default=_D.tolerance_m,
        help="Clustering tolerance, metres: neighbours are strictly closer than this "
        "(as PCL's radius search).")),
    (("--min-size",), "min_cluster_size", dict(
        type=click.IntRange(min=1), default=_D.min_cluster_size,
        help="Smallest cluster kept, in input points.")),
    (("--max-size",), "max_cluster_size", dict(
        type=click.IntRange(min=0), default=_D.max_cluster_size or 0,
        help="Largest cluster kept, in input points (0 = no limit).")),
    (("--method",), "method", dict(
        type=click.Choice([*method_names(), AUTO]), default=_D.method,
        help="Segmentation method after crop and plane removal: "
        + "; ".join(f"{m}: {get_method(m).summary}" for m in method_names())
        + f". {AUTO} (the default): {AUTO_ORGANIZED} on organized depth-camera images, "
        f"{AUTO_UNORGANIZED} on everything else (unorganized clouds, voxel grids, lidar scans), "
        "where the image methods cannot run. The JSON output says which method ran.")),
    (("--crease-chord",), "crease_chord_m", dict(
        type=FiniteFloatRange(min=0, min_open=True), default=_D.crease_chord_m,
        help="crease method: distance, metres, from a point to the two points on either side "
        "whose chord it is compared with to find concave creases.")),
    (("--crease-seed-sigmas",), "crease_seed_sigmas", dict(
        type=FiniteFloatRange(min=0, min_open=True), default=_D.crease_seed_sigmas,
        help="crease method: a pixel this many depth-noise sigmas behind its chord is on a "
        "crease (no seed).")),
    (("--crease-merge-sigmas",), "crease_merge_sigmas", dict(
        type=FiniteFloatRange(min=0, min_open=True), default=_D.crease_merge_sigmas,
        help="crease method: adjacent regions merge when the median concavity along their "
        "border is below this many sigmas.")),
]


def _param_name(decls: tuple[str, ...]) -> str:
    if len(decls) == 2:  # explicit name, as in ("--plane/--no-plane", "remove_plane")
        return decls[1]
    return decls[0].lstrip("-").replace("-", "_")


def segment_options_given(ctx: click.Context) -> list[str]:
    """The segmentation flags given on the command line of ``ctx``'s command (e.g.
    ``["--min-range"]``), for commands where they only apply to some inputs."""
    from click.core import ParameterSource

    return [decls[0] for decls, _, _ in _SEGMENT_OPTIONS
            if ctx.get_parameter_source(_param_name(decls)) == ParameterSource.COMMANDLINE]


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


def descriptor_options(command: Callable[..., Any]) -> Callable[..., Any]:
    """Add the descriptor options (features, normalisation, normal settings) to a command and
    hand it one ``descriptor`` argument (a checked
    :class:`~occlusion_cli.features.covariance.DescriptorConfig`)."""

    @functools.wraps(command)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        # imported here: the descriptor module loads numpy, not needed for `occlude --help`
        from occlusion_cli.features.covariance import DescriptorConfig, parse_features
        from occlusion_cli.features.normals import NormalParams

        try:
            features = kwargs.pop("features")
            kwargs["descriptor"] = DescriptorConfig(
                features=features if "+" in features else parse_features(features),
                normalisation=kwargs.pop("normalisation"),
                regulariser=kwargs.pop("regulariser"),
                normals=NormalParams(method=kwargs.pop("normal_method"), radius_m=kwargs.pop("normal_radius"),
                                     k=kwargs.pop("normal_k"), sample_half_px=kwargs.pop("normal_sample"),
                                     centre_step_px=kwargs.pop("normal_centre_step"),
                                     share_within_m=kwargs.pop("normal_share_within")),  # inf: every depth
                support_height=kwargs.pop("support_height"),
            )
        except ConfigError as exc:
            raise click.BadParameter(str(exc)) from None
        return command(*args, **kwargs)

    options = [
        click.option("--features", default=DEFAULT_FEATURES, show_default=True,
                     help="Per-point features: any of xyz, rgb, normals (or x, y, z, r, g, b, nx, ny, nz); "
                     "'+' joins blocks, each its own covariance descriptor (normals+xyz,normals: the "
                     "normals' covariance and the geometric one; the paper's is xyz,rgb,normals)."),
        click.option("--normalisation", type=click.Choice(["raw", "core"]), default="raw", show_default=True,
                     help="raw: metres, 0-255 colour (the paper); core: positions / largest |coordinate|, "
                     "colour / 255 (the authors' engine)."),
        click.option("--regulariser", type=click.Choice(["clip", "additive"]), default="clip",
                     show_default=True, help="Resolution floor: clip raises only directions that vary "
                     "less than the sensor resolves (real objects as the authors' engine describes them); "
                     "additive adds the floor to every covariance (the first version)."),
        click.option("--normal-method", type=click.Choice(list(NORMAL_METHODS)), default=DEFAULT_NORMAL_METHOD,
                     show_default=True, help="Normal neighbourhood: all within radius, k nearest, at most k "
                     "within radius; grid: a box of the radius at each pixel's depth on the image of an "
                     "organized camera cloud, cut at depth jumps; grid-segment: that box over the pixel's own "
                     "segment; grid-radius: radius normals with the neighbours looked up in the image; "
                     "grid-radius-segment: the same within the pixel's own segment "
                     "(grid methods fall back to radius on other clouds)."),
        click.option("--normal-radius", type=FiniteFloatRange(min=0, min_open=True), default=0.03,
                     show_default=True, help="Normal neighbourhood radius, metres."),
        click.option("--normal-k", type=click.IntRange(min=3), default=30, show_default=True,
                     help="Neighbours for knn normals, or the cap for hybrid."),
        click.option("--normal-sample", type=click.IntRange(min=0), default=DEFAULT_SAMPLE_HALF_PX,
                     show_default=True, help="grid-radius: scan each neighbourhood on a lattice of at most this "
                     "many pixels either side (0: every pixel, exactly the radius neighbourhood)."),
        click.option("--normal-centre-step", type=click.IntRange(min=1), default=DEFAULT_CENTRE_STEP_PX,
                     show_default=True, help="grid-radius: the pixels of each block of this many pixels square "
                     "within one segment share one normal (2: about 3x faster)."),
        click.option("--normal-share-within", type=click.FloatRange(min=0), default=DEFAULT_SHARE_WITHIN_M,
                     show_default=True,
                     help="grid-radius with --normal-centre-step > 1: a block shares its normal only where "
                     "it spans at most this many metres at its depth (inf: at every depth)."),
        click.option("--support-height/--no-support-height", default=False, show_default=True,
                     help="Add a block of one number: the log of the segment's top height above the support "
                     "plane (a can with its lower part hidden still stands taller than a mug). Needs the "
                     "plane: frames are segmented with it; simulated training views carry it in views.csv."),
    ]
    for option in reversed(options):
        wrapper = option(wrapper)
    return wrapper


def resume_option(command: Callable[..., Any]) -> Callable[..., Any]:
    """``--resume``: keep the complete outputs of an interrupted run of the same settings."""
    return click.option(
        "--resume", is_flag=True,
        help="Keep outputs an interrupted run of the same settings already wrote (checked: "
        "settings and input must be identical) and do only the rest.")(command)


def rgbd_options(command: Callable[..., Any]) -> Callable[..., Any]:
    """Add the options that say how a recording's depth images become clouds (``--color-topic``,
    ``--pair-tolerance-ms``) and hand the command one ``rgbd`` argument: an
    :class:`~occlusion_cli.io.rgbd.RgbdOptions`, or None when both keep their defaults."""

    @functools.wraps(command)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        color, tolerance_ms = kwargs.pop("color_topic"), kwargs.pop("pair_tolerance_ms")
        kwargs["rgbd"] = None
        if color != "auto" or tolerance_ms != 20.0:
            from occlusion_cli.io.rgbd import RgbdOptions

            kwargs["rgbd"] = RgbdOptions(color_topic=None if color.lower() == "none" else color,
                                         pair_tolerance_ns=round(tolerance_ms * 1e6))
        return command(*args, **kwargs)

    options = [
        click.option("--color-topic", default="auto", show_default=True,
                     help="Recordings of depth images: the colour image topic, 'auto' (the registered colour "
                     "image of the camera's namespace) or 'none' (depth alone). See docs/input-formats.md."),
        click.option("--pair-tolerance-ms", default=20.0, show_default=True, type=FiniteFloatRange(min=0),
                     help="Recordings of depth images: how far apart (header stamps) depth, colour and "
                     "CameraInfo may be to pair, milliseconds."),
    ]
    for option in reversed(options):
        wrapper = option(wrapper)
    return wrapper


# The default descriptor of describe and train: the normals' own covariance beside the
# geometric one (x, y, z + normals), weighted by the grid search. Chosen under the unseen-object
# protocol on the mOSD learn scenes and the simulator's unseen instances (docs/classification.md).
DEFAULT_FEATURES = "normals+xyz,normals"


def cache_options(command: Callable[..., Any]) -> Callable[..., Any]:
    """Add ``--cache-dir`` / ``--no-cache`` and hand the command one ``cache`` argument (a
    :class:`~occlusion_cli.learn.cache.DescriptorCache`, or None)."""

    @functools.wraps(command)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        from occlusion_cli.learn.cache import DescriptorCache, default_cache_dir

        root, off = kwargs.pop("cache_dir"), kwargs.pop("no_cache")
        kwargs["cache"] = None if off else DescriptorCache(root or default_cache_dir())
        return command(*args, **kwargs)

    wrapper = click.option("--no-cache", is_flag=True,
                           help="Describe every file again instead of reusing cached descriptors.")(wrapper)
    wrapper = click.option("--cache-dir", type=click.Path(file_okay=False, path_type=Path), default=None,
                           help="Where described dataset files are kept for reuse (default "
                           "$OCCLUDE_CACHE_DIR, else $XDG_CACHE_HOME/occlude, else ~/.cache/occlude).")(wrapper)
    return wrapper


def check_writable(path: Path, overwrite: bool) -> None:
    """Refuse (usage error, exit 2) to replace an existing ``path`` without ``--overwrite``."""
    if path.exists() and not overwrite:
        raise click.UsageError(f"{path} exists; pass --overwrite to replace it")


def check_creatable(path: Path) -> None:
    """Refuse (:class:`InputError`, exit 1, as a failed write would) an output ``path`` that
    cannot be created, without creating anything: its nearest existing parent must be a
    folder this process may write into (``FILE/sub/out.json`` never can be)."""
    import errno
    import os

    from occlusion_cli.io.atomic import output_error

    parent = path.absolute().parent
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    if not parent.is_dir():
        raise output_error(path, NotADirectoryError(errno.ENOTDIR, os.strerror(errno.ENOTDIR)))
    if not os.access(parent, os.W_OK | os.X_OK):
        raise output_error(path, PermissionError(errno.EACCES, os.strerror(errno.EACCES)))


def check_outputs(outputs: dict[str, Path | None], overwrite: bool) -> None:
    """Check every output file of a command before any work, so that a mistake in the last
    one cannot leave the first ones written: ``outputs`` maps an option name (``"--model"``)
    to its path (``None`` = not given). No two options may name the same file (the second
    write would silently replace the first), none may replace an existing file without
    ``--overwrite`` (usage errors, exit 2), and each must be creatable (:func:`check_creatable`)."""
    seen: dict[Path, str] = {}
    for option, path in outputs.items():
        if path is None:
            continue
        key = path.resolve()
        if key in seen:
            raise click.UsageError(f"{seen[key]} and {option} are the same file ({path}); give each its own path")
        seen[key] = option
        check_writable(path, overwrite)
    for path in outputs.values():
        if path is not None:
            check_creatable(path)
