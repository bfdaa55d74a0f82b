"""The registry of segmentation methods: the step of :func:`segment_cloud` that turns the points
left after the range crop and support-plane removal into segments.

Every method is one function in its own module under ``occlusion_cli/segment/``, registered
here by name and chosen by ``SegmentParams.method`` (``occlude segment --method NAME``, the
other frame commands and ``--config`` alike). The table below refers to each function by its
import path, so reading the names (for ``--help`` or for checking a config) imports nothing
heavy; a method's module is imported only when it runs.

The interface (:data:`MethodFunction`): a method receives one :class:`MethodInput` and returns
int64 (M,) segment ids, one per working point: any values >= 0 name segments, -1 = in no
segment; every point outside ``kept`` must be -1. The pipeline then numbers the segments by
size, applies the size limits and maps the labels back to the input points (through the voxel
grid when there is one), so methods do not do any of that.
"""

from __future__ import annotations

import dataclasses
import functools
import importlib
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    import numpy as np

    from occlusion_cli.features.grid_normals import Intrinsics
    from occlusion_cli.segment.params import SegmentParams

__all__ = [
    "AUTO",
    "MethodFunction",
    "MethodInput",
    "MethodSpec",
    "get_method",
    "method_names",
    "register_method",
    "resolve_method",
]

# The name that picks the best method the cloud allows (see resolve_method), and what it picks.
AUTO = "auto"
# crease separates touching objects (mOSD learn scenes F1 0.958 against 0.883 for Euclidean
# clustering, better in every category; docs/segmentation.md); it needs a pinhole camera's
# image, so unorganized clouds, voxel grids and organized lidar scans get Euclidean clustering.
AUTO_ORGANIZED = "crease"
AUTO_UNORGANIZED = "euclidean"


@dataclasses.dataclass(frozen=True)
class MethodInput:
    """What a segmentation method receives (arrays over the M *working* points).

    - ``stored_points``: (M, 3) metres, float32 or float64 as the cloud stores them. Without a
      voxel grid the working points are all the input points in input order (rows outside
      ``kept`` may be NaN); with one, the voxel centroids.
    - ``points``: the same as float64, converted on first use (a method that reads float32
      too takes ``stored_points`` and saves a frame-sized copy).
    - ``kept``: bool (M,), the points to segment: finite, in range, not on the support plane.
    - ``shape``: (height, width) when ``points`` is an organized image in row-major order
      (height * width == M), else None (unorganized input, or a voxel grid).
    - ``params``: the :class:`~occlusion_cli.segment.params.SegmentParams` of the run (the
      method reads its own fields from it).
    - ``colors``: uint8 (M, 3) RGB or None.
    - ``normals``: float64 (M, 3) normals the cloud already carries, or None (a method that
      needs normals then estimates them itself).
    - ``plane``: (4,) support-plane coefficients ``a x + b y + c z + d = 0`` (unit normal
      towards the sensor) or None when no plane was removed.
    """

    stored_points: np.ndarray
    kept: np.ndarray
    shape: tuple[int, int] | None
    params: SegmentParams
    colors: np.ndarray | None = None
    normals: np.ndarray | None = None
    plane: np.ndarray | None = None
    _camera: list[Any] = dataclasses.field(default_factory=list, init=False, repr=False, compare=False)

    @functools.cached_property
    def points(self) -> np.ndarray:
        """float64 (M, 3): ``stored_points``, converted once (a frozen dataclass allows this
        cache: cached_property writes the instance dict directly)."""
        import numpy

        return numpy.asarray(self.stored_points, dtype=numpy.float64)

    def intrinsics(self) -> Intrinsics | None:
        """The pinhole camera of an organized ``points`` image
        (:func:`~occlusion_cli.features.grid_normals.estimate_intrinsics`), None for an
        unorganized cloud or an image that is no pinhole camera's; estimated once per input
        (a method's ``accepts`` test and the method itself both ask)."""
        if not self._camera:
            from occlusion_cli.features.grid_normals import estimate_intrinsics

            self._camera.append(None if self.shape is None else estimate_intrinsics(self.stored_points, self.shape))
        camera: Intrinsics | None = self._camera[0]
        return camera

    def fitted_intrinsics(self) -> Intrinsics | None:
        """What :meth:`intrinsics` found, without fitting: None when no method asked, or when
        the image is no pinhole camera's."""
        camera: Intrinsics | None = self._camera[0] if self._camera else None
        return camera


# A method: MethodInput -> int64 (M,) segment ids (-1 = none; -1 wherever not kept).
MethodFunction = Callable[[MethodInput], "np.ndarray"]


@dataclasses.dataclass(frozen=True)
class MethodSpec:
    """One registered method: ``name``, ``target`` (``"package.module:function"``, imported on
    first use, or the function itself), ``organized_only`` (needs ``MethodInput.shape``: an
    organized cloud without a voxel grid), a one-line ``summary`` for ``--help`` and docs, and
    optionally ``accepts`` (same forms: ``MethodInput -> bool``), whether the method can run
    on a given input (e.g. a pinhole camera's image), and ``fallback``, the method that runs
    instead where it cannot (None: the method raises its own error). ``auto`` falls back to
    :data:`AUTO_UNORGANIZED` where its method cannot run. Either way
    ``Segmentation.method`` names the method that ran."""

    name: str
    target: str | MethodFunction
    organized_only: bool
    summary: str
    accepts: str | Callable[[MethodInput], bool] | None = None
    fallback: str | None = None

    def load(self) -> MethodFunction:
        loaded: MethodFunction = _load(self.target)
        return loaded

    def can_run(self, inp: MethodInput) -> bool:
        """Whether the method accepts ``inp`` (True when it declares no ``accepts`` test)."""
        if self.organized_only and inp.shape is None:
            return False
        return True if self.accepts is None else bool(_load(self.accepts)(inp))


def _load(target: Any) -> Any:
    if callable(target):
        return target
    module, _, function = str(target).partition(":")
    return getattr(importlib.import_module(module), function)


_REGISTRY: dict[str, MethodSpec] = {}


def register_method(
    name: str,
    target: str | MethodFunction,
    *,
    organized_only: bool,
    summary: str,
    accepts: str | Callable[[MethodInput], bool] | None = None,
    fallback: str | None = None,
) -> MethodSpec:
    """Add a method under ``name`` (lower case, no spaces; not ``auto``). Registering a name
    twice is an error, so two modules cannot silently replace each other's method."""
    if not name or name != name.strip().lower() or " " in name or name == AUTO:
        raise ValueError(f"bad segmentation method name {name!r}")
    if name in _REGISTRY:
        raise ValueError(f"segmentation method {name!r} is already registered")
    spec = MethodSpec(name, target, organized_only, summary, accepts, fallback)
    _REGISTRY[name] = spec
    return spec


def method_names() -> list[str]:
    """The registered method names, in registration order."""
    return list(_REGISTRY)


def get_method(name: str) -> MethodSpec:
    """The :class:`MethodSpec` of ``name``; :class:`KeyError` naming the choices if unknown."""
    try:
        return _REGISTRY[name]
    except KeyError:
        raise KeyError(
            f"unknown segmentation method {name!r} (choices: {', '.join(method_names())})"
        ) from None


def pinhole_image(inp: MethodInput) -> bool:
    """Whether ``inp`` is an organized image from a pinhole camera (a depth camera's frame;
    not an organized lidar scan): the ``accepts`` test of the image-grid methods."""
    return inp.intrinsics() is not None


def runnable(spec: MethodSpec, inp: MethodInput, auto: bool) -> MethodSpec:
    """The method that actually runs for ``spec`` on ``inp``: ``spec`` itself where it can
    run, else its ``fallback``, or for ``auto`` :data:`AUTO_UNORGANIZED`; a method without a
    fallback that cannot run is returned as is (it raises its own error)."""
    if spec.can_run(inp):
        return spec
    if auto:
        return get_method(AUTO_UNORGANIZED)
    return get_method(spec.fallback) if spec.fallback else spec


def resolve_method(name: str, organized: bool) -> MethodSpec:
    """The method that runs for ``name`` on a cloud that is (not) ``organized`` (organized =
    an image of points, no voxel grid). ``auto`` picks :data:`AUTO_ORGANIZED` for organized
    clouds and :data:`AUTO_UNORGANIZED` otherwise. A method that needs an organized cloud
    raises :class:`~occlusion_cli.errors.SegmentationError` on an unorganized one."""
    from occlusion_cli.errors import SegmentationError

    if name == AUTO:
        return get_method(AUTO_ORGANIZED if organized else AUTO_UNORGANIZED)
    try:
        spec = get_method(name)
    except KeyError as exc:
        raise SegmentationError(str(exc.args[0])) from None
    if spec.organized_only and not organized:
        raise SegmentationError(
            f"segmentation method {name!r} needs an organized cloud (an image of points) "
            f"without a voxel grid; use method 'euclidean' or 'auto' for this one"
        )
    return spec


# The built-in methods. To add one: a module under segment/ with a MethodFunction, and a line
# here (so that its name is known without importing it).
register_method(
    "euclidean",
    "occlusion_cli.segment.euclidean:segment_euclidean",
    organized_only=False,
    summary="Euclidean clustering with PCL's semantics (--tolerance), the paper's method; any "
    "cloud; objects that touch become one segment",
)
register_method(
    "crease",
    "occlusion_cli.segment.crease:segment_crease",
    organized_only=True,
    accepts="occlusion_cli.segment.methods:pinhole_image",
    summary="connected surfaces of a depth image, split at concave creases and depth steps "
    "(thresholds from the sensor's depth noise); separates touching objects, splits an "
    "object at its own concave folds (handles); depth-camera images only",
)
register_method(
    "euclidean-grid",
    "occlusion_cli.segment.grid:segment_euclidean_grid",
    organized_only=True,
    accepts="occlusion_cli.segment.grid:accepts",
    summary="Euclidean clustering (--tolerance) with neighbours looked up on the image grid of "
    "an organized camera cloud: 10-50x faster, the same partition as euclidean on every real "
    "frame measured (docs/performance.md)",
    fallback="euclidean",  # an organized lidar scan: the same clustering, exactly
)
