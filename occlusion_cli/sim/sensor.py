"""The Asus Xtion Pro Live model: a pinhole RGB-D camera that ray casts the scene's meshes.

Geometry: 640 x 480 pixels (lower resolutions allowed) with a 58 x 45 degree field of view, so
fx = (W / 2) / tan(29 deg) and fy = (H / 2) / tan(22.5 deg); pixel (row, col) looks along
((col - cx) / fx, (row - cy) / fy, 1) in the camera optical frame (z forward, x right, y down).
Occlusion is true: open3d's ``RaycastingScene`` returns the first surface each ray meets.

Depth, in this order (each step is why real Xtion frames look the way they do):

1. true depth z (metres along the optical axis) of the first hit;
2. returns at grazing incidence (|cos| below ``grazing_cos``) and a random ``dropout``
   fraction are lost (NaN), as structured light fails on steep surfaces and speckle gaps;
3. axial noise, Gaussian with sigma_z = a + b (z - z0)^2, a = 0.0012 m, b = 0.0019 m^-1,
   z0 = 0.4 m (Nguyen, Izadi and Lovell 2012);
4. disparity quantisation: the sensor measures disparity d = fx * baseline / z in steps of
   ``disparity_step_px`` (1/8 pixel, baseline 0.075 m, as Kinect-class devices) on its native
   640-pixel-wide depth image (fx = 577.3 px, whatever output resolution is chosen), so the
   depth step grows as z^2 / (fx * baseline) * step: 2.9 mm at 1 m, 1.2 cm at 2 m, 2.6 cm at 3 m;
5. measured depth outside 0.8-3.5 m -> NaN.

Colour is the surface texture times Lambertian shading from a light at the camera, plus
Gaussian noise (``color_noise`` digital numbers), clipped to 0-255. Every pixel carries the
ground-truth ``label`` (instance id, uint32, 0 = floor / none / invalid) and ``class_id``
(uint16, 0 = none).
"""

from __future__ import annotations

import dataclasses
import math
from typing import TYPE_CHECKING, Any

import numpy as np

from occlusion_cli import xtion
from occlusion_cli.cloud import PointCloud
from occlusion_cli.errors import ConfigError

if TYPE_CHECKING:
    from occlusion_cli.sim.scene import Scene

INVALID = 0xFFFFFFFF  # open3d's RaycastingScene.INVALID_ID


class Raycaster:
    """A scene's meshes in one open3d ``RaycastingScene`` (objects, then the floor), plus one
    scene per object alone for visibility ratios (built lazily)."""

    def __init__(self, scene: Scene) -> None:
        import open3d as o3d

        self._o3d = o3d
        self.scene = scene
        self.rc = o3d.t.geometry.RaycastingScene()
        n = len(scene.objects)
        self.geometry_instance = np.zeros(n + 1, dtype=np.uint32)
        self.geometry_class = np.zeros(n + 1, dtype=np.uint16)
        self.world_vertices = []
        for k, obj in enumerate(scene.objects):
            verts = obj.world_vertices()
            self.world_vertices.append(verts)
            gid = self.rc.add_triangles(self._tensor_mesh(verts, obj.obj.mesh.triangles))
            if gid != k:
                raise RuntimeError("unexpected geometry id order")
            self.geometry_instance[k] = obj.instance_id
            self.geometry_class[k] = obj.class_id
        self.floor_geometry = -1
        if scene.floor is not None:
            fv, ft = scene.floor.mesh()
            self.floor_geometry = self.rc.add_triangles(self._tensor_mesh(fv, ft))
        self._alone: dict[int, Any] = {}

    def _tensor_mesh(self, vertices: np.ndarray, triangles: np.ndarray):
        o3d = self._o3d
        mesh = o3d.t.geometry.TriangleMesh()
        mesh.vertex.positions = o3d.core.Tensor(np.ascontiguousarray(vertices, dtype=np.float32))
        mesh.triangle.indices = o3d.core.Tensor(np.ascontiguousarray(triangles, dtype=np.int32))
        return mesh

    def cast(self, rays: np.ndarray) -> dict[str, np.ndarray]:
        """Cast (N, 6) float32 rays (origin, direction); returns t_hit, geometry_ids,
        primitive_ids, primitive_normals as numpy arrays."""
        out = self.rc.cast_rays(self._o3d.core.Tensor.from_numpy(np.ascontiguousarray(rays, dtype=np.float32)))
        return {k: out[k].numpy() for k in ("t_hit", "geometry_ids", "primitive_ids", "primitive_normals")}

    def cast_alone(self, index: int, rays: np.ndarray) -> np.ndarray:
        """t_hit (N,) of rays against object ``index`` alone (inf where missed)."""
        rc = self._alone.get(index)
        if rc is None:
            rc = self._o3d.t.geometry.RaycastingScene()
            obj = self.scene.objects[index]
            rc.add_triangles(self._tensor_mesh(self.world_vertices[index], obj.obj.mesh.triangles))
            self._alone[index] = rc
        return rc.cast_rays(self._o3d.core.Tensor.from_numpy(np.ascontiguousarray(rays, dtype=np.float32)))["t_hit"].numpy()


@dataclasses.dataclass
class SensorFrame:
    """One simulated frame: the organized cloud and per-object visibility (noise-free ray
    cast, within the depth range, before dropouts).

    ``visible_pixels[i]``: pixels of instance i in the scene; ``alone_pixels[i]``: pixels it
    covers rendered alone from the same pose. Only objects with ``alone_pixels > 0`` appear.
    """

    cloud: PointCloud
    visible_pixels: dict[int, int]
    alone_pixels: dict[int, int]

    def visible_fraction(self, instance_id: int) -> float:
        """visible / alone pixels of an instance in view (0-1)."""
        return self.visible_pixels.get(instance_id, 0) / self.alone_pixels[instance_id]


def look_at(eye: np.ndarray, target: np.ndarray, up: np.ndarray | None = None) -> np.ndarray:
    """Pose (4, 4) of a camera optical frame at ``eye`` looking at ``target`` (world, metres).

    Optical frame: z toward the target, x right, y down (image rows), with world ``up`` above.
    """
    eye = np.asarray(eye, dtype=np.float64)
    up = np.array([0.0, 0.0, 1.0]) if up is None else np.asarray(up, dtype=np.float64)
    z = np.asarray(target, dtype=np.float64) - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-9:
        raise ConfigError("look_at: viewing direction is parallel to up")
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    pose = np.eye(4)
    pose[:3, 0], pose[:3, 1], pose[:3, 2], pose[:3, 3] = x, y, z, eye
    return pose


@dataclasses.dataclass(frozen=True)
class XtionSensor:
    """The sensor model's parameters (see module doc). Lengths in metres, angles in degrees."""

    width: int = xtion.WIDTH_PX
    height: int = xtion.HEIGHT_PX
    hfov_deg: float = xtion.H_FOV_DEG
    vfov_deg: float = xtion.V_FOV_DEG
    min_range_m: float = xtion.MIN_RANGE_M
    max_range_m: float = xtion.MAX_RANGE_M
    noise_a_m: float = 0.0012
    noise_b_per_m: float = 0.0019
    noise_z0_m: float = 0.4
    baseline_m: float = 0.075
    disparity_step_px: float = 0.125
    native_width_px: int = xtion.WIDTH_PX
    dropout: float = 0.003
    grazing_cos: float = 0.08
    color_noise: float = 3.0
    ambient: float = 0.45

    def __post_init__(self) -> None:
        if self.width < 2 or self.height < 2:
            raise ConfigError(f"sensor resolution {self.width}x{self.height} is too small")
        if not (0 < self.hfov_deg < 179 and 0 < self.vfov_deg < 179):
            raise ConfigError("field of view must be within 0-179 degrees")
        if not 0 < self.min_range_m < self.max_range_m:
            raise ConfigError("need 0 < min_range_m < max_range_m")
        if self.disparity_step_px < 0 or not 0 <= self.dropout < 1:
            raise ConfigError("disparity_step_px must be >= 0 and dropout within 0-1")

    @property
    def fx(self) -> float:
        return (self.width / 2) / math.tan(math.radians(self.hfov_deg) / 2)

    @property
    def fy(self) -> float:
        return (self.height / 2) / math.tan(math.radians(self.vfov_deg) / 2)

    @property
    def cx(self) -> float:
        return (self.width - 1) / 2

    @property
    def cy(self) -> float:
        return (self.height - 1) / 2

    def intrinsics(self) -> np.ndarray:
        """The (3, 3) camera matrix K."""
        return np.array([[self.fx, 0, self.cx], [0, self.fy, self.cy], [0, 0, 1.0]])

    def sigma_z_m(self, z_m: np.ndarray) -> np.ndarray:
        """Axial noise standard deviation (metres) at depth ``z_m`` (Nguyen et al. 2012)."""
        return self.noise_a_m + self.noise_b_per_m * (np.asarray(z_m) - self.noise_z0_m) ** 2

    @property
    def disparity_fx(self) -> float:
        """Focal length (pixels) of the native ``native_width_px`` depth image, in which the
        disparity is measured: quantisation does not change when a lower output resolution
        is chosen for speed."""
        return (self.native_width_px / 2) / math.tan(math.radians(self.hfov_deg) / 2)

    def depth_step_m(self, z_m: np.ndarray) -> np.ndarray:
        """Depth quantisation step (metres) at depth ``z_m``: z^2 step / (fx_native baseline)."""
        return np.asarray(z_m) ** 2 * self.disparity_step_px / (self.disparity_fx * self.baseline_m)

    def pixel_directions(self) -> np.ndarray:
        """(H*W, 3) ray directions in the optical frame with z = 1, row-major."""
        cols = (np.arange(self.width) - self.cx) / self.fx
        rows = (np.arange(self.height) - self.cy) / self.fy
        d = np.empty((self.height, self.width, 3))
        d[..., 0] = cols[None, :]
        d[..., 1] = rows[:, None]
        d[..., 2] = 1.0
        return d.reshape(-1, 3)

    def _rays(self, camera_pose: np.ndarray, directions: np.ndarray) -> np.ndarray:
        rays = np.empty((len(directions), 6), dtype=np.float32)
        rays[:, :3] = camera_pose[:3, 3]
        rot = camera_pose[:3, :3].astype(np.float32)
        # Three broadcasts instead of a (N, 3) @ (3, 3) matmul: faster, no BLAS threads.
        for j in range(3):
            rays[:, 3 + j] = directions[:, 0] * rot[j, 0] + directions[:, 1] * rot[j, 1] + directions[:, 2] * rot[j, 2]
        return rays

    def render(
        self,
        scene: Scene,
        camera_pose: np.ndarray,
        rng: np.random.Generator,
        stamp_ns: int = 0,
        frame_id: str = "camera_optical",
        visibility: bool = True,
    ) -> SensorFrame:
        """Render one frame seen from ``camera_pose`` (4, 4, optical frame -> world).

        Returns the organized cloud (H*W points, float32, camera optical frame, NaN where
        there is no return) with colours, ``label`` and ``class_id`` fields,
        ``sensor_pose`` identity and ``world_pose`` = ``camera_pose``. ``rng`` draws the
        noise; the number of draws is fixed per frame, so frames are reproducible.
        """
        camera_pose = np.asarray(camera_pose, dtype=np.float64)
        if camera_pose.shape != (4, 4) or not np.all(np.isfinite(camera_pose)):
            raise ConfigError("camera_pose must be a finite (4, 4) matrix")
        rc = scene.raycaster()
        dirs_cam, dir_norm = self._directions()
        rays = self._rays(camera_pose, dirs_cam)
        hit = rc.cast(rays)
        n = len(dirs_cam)

        # Fixed-size draws: the same number of random numbers whatever the scene holds.
        # float32 draws: half the time of float64, and far finer than the noise they model.
        gauss = rng.standard_normal(n, dtype=np.float32)
        lost = rng.random(n, dtype=np.float32) < self.dropout
        color_gauss = rng.standard_normal((n, 3), dtype=np.float32)

        geom_all = hit["geometry_ids"]
        hi = np.flatnonzero(geom_all != INVALID)  # only pixels with a hit are worked on
        geom = geom_all[hi]
        z_true = hit["t_hit"][hi].astype(np.float64)  # ray direction has unit z: t_hit = depth
        dir_world = rays[hi, 3:]
        normals = hit["primitive_normals"][hi]
        cos_inc = np.abs(np.einsum("ij,ij->i", normals, dir_world)) / dir_norm[hi]

        z = z_true + self.sigma_z_m(z_true) * gauss[hi]
        if self.disparity_step_px > 0:
            fb = self.disparity_fx * self.baseline_m
            with np.errstate(divide="ignore"):
                q = np.round(fb / z / self.disparity_step_px) * self.disparity_step_px
                z = np.where(q > 0, fb / q, np.inf)
        valid = ~lost[hi] & (cos_inc >= self.grazing_cos) & (z >= self.min_range_m) & (z <= self.max_range_m)

        points = np.full((n, 3), np.nan, dtype=np.float32)
        points[hi[valid]] = (dirs_cam[hi[valid]] * z[valid, None]).astype(np.float32)

        # Colour: texture at the (noise-free) hit point, shaded, plus noise.
        col = np.zeros((len(hi), 3), dtype=np.float64)
        hit_world = camera_pose[:3, 3] + dir_world.astype(np.float64) * z_true[:, None]
        prim = hit["primitive_ids"][hi]
        n_obj = len(scene.objects)
        for k, placed in enumerate(scene.objects):
            sel = np.flatnonzero(geom == k)
            if len(sel):
                inv = np.linalg.inv(placed.pose)
                local = hit_world[sel] @ inv[:3, :3].T + inv[:3, 3]
                col[sel] = placed.obj.mesh.colors_at(local, prim[sel])
        if scene.floor is not None:
            sel = np.flatnonzero(geom == rc.floor_geometry)
            if len(sel):
                on_floor = hit_world[sel]
                on_floor[:, 2] = 0.0  # float noise about z = 0 would flip 3-D texture cells
                col[sel] = scene.floor.texture.colors(on_floor)
        col *= (self.ambient + (1.0 - self.ambient) * cos_inc)[:, None]
        colors_f = color_gauss
        colors_f *= np.float32(self.color_noise)
        colors_f[hi] += col.astype(np.float32)
        np.round(colors_f, out=colors_f)
        colors = np.clip(colors_f, 0, 255, out=colors_f).astype(np.uint8)

        label = np.zeros(n, dtype=np.uint32)
        class_id = np.zeros(n, dtype=np.uint16)
        is_object = valid & (geom < n_obj)
        label[hi[is_object]] = rc.geometry_instance[geom[is_object]]
        class_id[hi[is_object]] = rc.geometry_class[geom[is_object]]

        visible: dict[int, int] = {}
        alone: dict[int, int] = {}
        if visibility:
            in_range = (z_true >= self.min_range_m) & (z_true <= self.max_range_m)
            counts = np.bincount(geom[in_range & (geom < n_obj)].astype(np.int64), minlength=n_obj)
            for k, placed in enumerate(scene.objects):
                alone_count = self._alone_pixels(rc, k, camera_pose)
                if alone_count > 0:
                    alone[placed.instance_id] = alone_count
                    visible[placed.instance_id] = int(counts[k])

        cloud = PointCloud(
            points=points,
            colors=colors,
            fields={"label": label, "class_id": class_id},
            shape=(self.height, self.width),
            stamp_ns=stamp_ns,
            frame_id=frame_id,
            sensor_pose=np.eye(4),
            world_pose=camera_pose,
        )
        return SensorFrame(cloud, visible, alone)

    def _directions(self) -> tuple[np.ndarray, np.ndarray]:
        """Cached float32 pixel directions (H*W, 3) and their lengths (H*W,)."""
        cached = _DIRECTION_CACHE.get(self)
        if cached is None:
            d = self.pixel_directions().astype(np.float32)
            cached = (d, np.linalg.norm(d, axis=1))
            _DIRECTION_CACHE[self] = cached
        return cached

    def _alone_pixels(self, rc: Raycaster, index: int, camera_pose: np.ndarray) -> int:
        """Pixels object ``index`` covers within the depth range when rendered alone.

        Only the pixels inside the image box of its projected vertices are cast (faster).
        """
        world_to_cam = np.linalg.inv(camera_pose)
        v = rc.world_vertices[index] @ world_to_cam[:3, :3].T + world_to_cam[:3, 3]
        if np.all(v[:, 2] <= 0):
            return 0
        if np.any(v[:, 2] <= 1e-6):
            rows = np.arange(self.height)
            cols = np.arange(self.width)
        else:
            u = v[:, 0] / v[:, 2] * self.fx + self.cx
            w = v[:, 1] / v[:, 2] * self.fy + self.cy
            c0, c1 = int(max(0, math.floor(u.min()))), int(min(self.width - 1, math.ceil(u.max())))
            r0, r1 = int(max(0, math.floor(w.min()))), int(min(self.height - 1, math.ceil(w.max())))
            if c0 > c1 or r0 > r1:
                return 0
            rows = np.arange(r0, r1 + 1)
            cols = np.arange(c0, c1 + 1)
        idx = (rows[:, None] * self.width + cols[None, :]).ravel()
        rays = self._rays(camera_pose, self._directions()[0][idx])
        t = rc.cast_alone(index, rays)
        return int(np.count_nonzero((t >= self.min_range_m) & (t <= self.max_range_m)))


_DIRECTION_CACHE: dict[XtionSensor, tuple[np.ndarray, np.ndarray]] = {}
