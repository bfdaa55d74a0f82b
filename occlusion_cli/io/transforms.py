"""Rigid transforms, in one place: quaternions, planar poses, the tf buffer and poses.csv.

Every reader, writer and algorithm that turns a rotation into a matrix, interpolates between
two poses or reads a poses table uses this module, so that conventions agree everywhere:

- Quaternions are ``(x, y, z, w)``, the order of ROS, tf and Foxglove (and of
  ``scipy.spatial.transform.Rotation``, which does the arithmetic); PCD's VIEWPOINT stores
  ``w x y z`` and its reader / writer reorder.
- A pose is a (4, 4) homogeneous transform ``T_parent<-child``: it maps points of the child
  frame into the parent frame.
- A planar pose is (x m, y m, yaw rad ccw about z): :func:`planar_pose` and
  :func:`planar_from_pose` convert.
- :class:`TransformBuffer` holds timed tf edges (``/tf``, ``/tf_static``, odometry) and
  answers chain lookups at a stamp, interpolating each edge (lerp + slerp), never
  extrapolating beyond a tolerance.
- The poses table (``poses.csv``) is read by :func:`read_poses` alone (format below).

scipy is imported inside the functions that need it (it costs about 0.6 s), and the identity
rotation, which most PCD files carry, never needs it.

poses.csv
---------
Columns (header row required, order free, unknown columns ignored):

- ``frame``: the frame's file name, relative to the table's folder (e.g. ``000012.pcd``).
- ``stamp_ns``: acquisition time, integer nanoseconds, strictly increasing down the table.
- ``x``, ``y``: robot position in the world frame, metres; ``yaw``: heading, radians (ccw).
- ``v``, ``omega`` (optional): the commands logged at that frame, m/s and rad/s. A cell may be
  empty when nothing was logged for that frame.
- ``cloud_frame`` (optional): the ``frame_id`` of the cloud's points (``occlude ingest``
  writes the source message's frame_id).
- ``log_time_ns`` (optional): the log time of the message the frame came from (``occlude
  ingest``), so that results of the folder line up with the source recording.
- ``tx ty tz qx qy qz qw`` (optional, all seven or none): the full transform world <- cloud
  frame; a row may leave all seven empty (then its planar pose is used).

The unit-suffixed spellings ``x_m``, ``y_m``, ``yaw_rad``, ``v_mps``, ``omega_rps`` are accepted
as aliases (the simulator writes them). Blank lines and lines starting with ``#`` are skipped.
Every bad value is a :class:`~occlusion_cli.errors.PosesError` naming the file and the row
(1-based line number of the CSV).
"""

from __future__ import annotations

import bisect
import csv
import dataclasses
import io
import math
import os
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path

import numpy as np

from occlusion_cli.errors import PosesError
from occlusion_cli.io.atomic import atomic_write_text

# --------------------------------------------------------------------------------------------
# Quaternions and poses
# --------------------------------------------------------------------------------------------

_IDENTITY_XYZW = (0.0, 0.0, 0.0, 1.0)


def _checked_quaternion(quaternion_xyzw: Iterable[float]) -> np.ndarray:
    q = np.asarray(list(quaternion_xyzw), dtype=np.float64)
    if q.shape != (4,) or not np.all(np.isfinite(q)):
        raise ValueError(f"invalid quaternion {q}")
    with np.errstate(over="ignore"):
        norm = float(np.linalg.norm(q))
    if not norm > 1e-12 or not math.isfinite(norm):
        raise ValueError(f"invalid quaternion {q} (zero or overflowing norm)")
    return q / norm


def quaternion_to_matrix(quaternion_xyzw: Iterable[float]) -> np.ndarray:
    """Rotation matrix (3, 3) of a quaternion (x, y, z, w), normalised first.

    ValueError for a quaternion that is not 4 finite numbers or has (near) zero norm.
    """
    q = _checked_quaternion(quaternion_xyzw)
    if tuple(q) == _IDENTITY_XYZW:
        return np.eye(3)
    # scipy's Rotation.from_quat(q).as_matrix(), its normalisation and products in its order
    # (equal bit for bit: tests/io/test_rotation.py), without importing scipy.spatial (0.4 s
    # of every process that reads a frame with a VIEWPOINT or a pose)
    x, y, z, w = (float(v) for v in q / np.linalg.norm(q))
    x2, y2, z2, w2 = x * x, y * y, z * z, w * w
    xy, zw, xz, yw, yz, xw = x * y, z * w, x * z, y * w, y * z, x * w
    return np.array([
        [x2 - y2 - z2 + w2, 2 * (xy - zw), 2 * (xz + yw)],
        [2 * (xy + zw), -x2 + y2 - z2 + w2, 2 * (yz - xw)],
        [2 * (xz - yw), 2 * (yz + xw), -x2 - y2 + z2 + w2],
    ])


def matrix_to_quaternion(rotation: np.ndarray) -> tuple[float, float, float, float]:
    """Unit quaternion (x, y, z, w), w >= 0, of a rotation matrix (3, 3).

    The matrix is assumed orthonormal (callers check when it matters); scipy projects a
    slightly non-orthonormal one onto the nearest rotation.
    """
    m = np.asarray(rotation, dtype=np.float64)
    if m.shape != (3, 3) or not np.all(np.isfinite(m)):
        raise ValueError(f"invalid rotation matrix {m.tolist()}")
    if np.array_equal(m, np.eye(3)):
        return _IDENTITY_XYZW
    from scipy.spatial.transform import Rotation

    x, y, z, w = (float(v) for v in Rotation.from_matrix(m).as_quat(canonical=True))
    return x, y, z, w


def pose_matrix(translation: Iterable[float], quaternion_xyzw: Iterable[float]) -> np.ndarray:
    """4x4 homogeneous transform from a translation (m) and a quaternion (x, y, z, w)."""
    t = np.eye(4)
    t[:3, :3] = quaternion_to_matrix(quaternion_xyzw)
    t[:3, 3] = list(translation)
    return t


def planar_pose(x_m: float, y_m: float, yaw_rad: float, z_m: float = 0.0) -> np.ndarray:
    """(4, 4) pose of a planar pose: rotation ``yaw_rad`` about z, then translation
    (x, y, z) metres."""
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    return np.array([[c, -s, 0.0, x_m], [s, c, 0.0, y_m], [0.0, 0.0, 1.0, z_m], [0.0, 0.0, 0.0, 1.0]])


def planar_from_pose(pose: np.ndarray) -> tuple[float, float, float]:
    """(x m, y m, yaw rad) of a (4, 4) pose: its translation in the xy plane and the heading of
    its x axis (the projection of a pose that is not planar)."""
    t = np.asarray(pose, dtype=np.float64)
    return float(t[0, 3]), float(t[1, 3]), math.atan2(float(t[1, 0]), float(t[0, 0]))


def slerp(q0: Iterable[float], q1: Iterable[float], u: float) -> np.ndarray:
    """Spherical interpolation of quaternions (x, y, z, w) at fraction u in [0, 1] (the short
    way round), as a unit quaternion."""
    from scipy.spatial.transform import Rotation, Slerp

    rotations = Rotation.from_quat(np.stack([_checked_quaternion(q0), _checked_quaternion(q1)]))
    return np.asarray(Slerp([0.0, 1.0], rotations)([float(u)]).as_quat()[0], dtype=np.float64)


def interpolate_pose(t0: np.ndarray, t1: np.ndarray, u: float) -> np.ndarray:
    """The pose a fraction u in [0, 1] of the way from t0 to t1 (4, 4): linear in translation,
    slerp in rotation."""
    from scipy.spatial.transform import Rotation, Slerp

    out = np.eye(4)
    out[:3, 3] = (1 - u) * t0[:3, 3] + u * t1[:3, 3]
    rotations = Rotation.from_matrix(np.stack([t0[:3, :3], t1[:3, :3]]))
    out[:3, :3] = Slerp([0.0, 1.0], rotations)([float(u)]).as_matrix()[0]
    return out


# --------------------------------------------------------------------------------------------
# The tf buffer
# --------------------------------------------------------------------------------------------


@dataclasses.dataclass
class _Edge:
    """Samples of one tf edge parent <- child, sorted by stamp when looked up."""

    parent: str
    static: bool
    stamps: list[int] = dataclasses.field(default_factory=list)
    poses: list[np.ndarray] = dataclasses.field(default_factory=list)
    _sorted: bool = True

    def add(self, stamp_ns: int, pose: np.ndarray) -> None:
        if self.stamps and stamp_ns < self.stamps[-1]:
            self._sorted = False
        self.stamps.append(int(stamp_ns))
        self.poses.append(pose)

    def at(self, stamp_ns: int, tolerance_ns: int) -> np.ndarray | None:
        if not self._sorted:
            order = sorted(range(len(self.stamps)), key=self.stamps.__getitem__)
            self.stamps = [self.stamps[i] for i in order]
            self.poses = [self.poses[i] for i in order]
            self._sorted = True
        if self.static:
            return self.poses[-1]
        k = bisect.bisect_left(self.stamps, stamp_ns)
        n = len(self.stamps)
        if k < n and self.stamps[k] == stamp_ns:
            return self.poses[k]
        if k == 0 or k == n:
            j = 0 if k == 0 else n - 1
            return self.poses[j] if abs(self.stamps[j] - stamp_ns) <= tolerance_ns else None
        t0, t1 = self.stamps[k - 1], self.stamps[k]
        return interpolate_pose(self.poses[k - 1], self.poses[k], (stamp_ns - t0) / (t1 - t0))


class TransformBuffer:
    """Timed transforms between frames (a tree: each child has one parent), like tf2's buffer.

    An edge parent <- child holds samples (stamp_ns, translation m, quaternion xyzw); static
    edges hold one that is valid at every time. :meth:`lookup` composes the chain between two
    frames, interpolating each dynamic edge at the requested stamp (lerp for translation, slerp
    for rotation) and never extrapolating beyond ``tolerance_ns`` past the first/last sample.
    Frame names are compared without a leading ``/``.
    """

    def __init__(self) -> None:
        self.edges: dict[str, _Edge] = {}
        self.conflicts = 0

    def add(self, parent: str, child: str, stamp_ns: int, translation: Iterable[float],
            rotation_xyzw: Iterable[float], *, static: bool = False) -> None:
        """Add a sample of parent <- child; ValueError for a non-finite or non-unit transform
        (ROS requires unit quaternions: far from unit means a corrupt or unset rotation)."""
        parent, child = parent.lstrip("/"), child.lstrip("/")
        if not parent or not child or parent == child:
            return
        t = np.asarray(list(translation), dtype=np.float64)
        q = np.asarray(list(rotation_xyzw), dtype=np.float64)
        if t.shape != (3,) or q.shape != (4,) or not (np.all(np.isfinite(t)) and np.all(np.isfinite(q))):
            raise ValueError(f"non-finite transform {parent} <- {child}")
        with np.errstate(over="ignore"):  # a corrupt 1e300 component is refused, not warned
            norm = float(np.linalg.norm(q))
        if not 0.5 < norm < 2.0:
            raise ValueError(f"transform {parent} <- {child} has a non-unit quaternion {q.tolist()}")
        edge = self.edges.get(child)
        if edge is None:
            edge = self.edges[child] = _Edge(parent, static)
        elif edge.parent != parent:
            self.conflicts += 1  # tf allows re-parenting; we keep the first parent seen
            return
        if static:
            edge.static = True
            edge.stamps, edge.poses = [], []
        edge.add(stamp_ns, pose_matrix(t, q))

    def __len__(self) -> int:
        return len(self.edges)

    def frames(self) -> set[str]:
        return set(self.edges) | {e.parent for e in self.edges.values()}

    def root(self, frame: str) -> str:
        """The top of the tree above ``frame``."""
        frame = frame.lstrip("/")
        seen = {frame}
        while frame in self.edges:
            frame = self.edges[frame].parent
            if frame in seen:
                break  # a cycle in the recorded tf: stop rather than loop
            seen.add(frame)
        return frame

    def _to_root(self, frame: str, stamp_ns: int, tolerance_ns: int) -> dict[str, np.ndarray]:
        """{ancestor: T_ancestor<-frame} for frame and each ancestor reachable at stamp_ns
        (climbing stops at an edge with no sample close enough)."""
        out = {frame: np.eye(4)}
        acc = np.eye(4)
        while frame in self.edges:
            edge = self.edges[frame]
            t = edge.at(stamp_ns, tolerance_ns)
            if t is None:
                break
            acc = t @ acc
            frame = edge.parent
            if frame in out:
                break  # a cycle in the recorded tf
            out[frame] = acc
        return out

    def lookup(self, target: str, source: str, stamp_ns: int, tolerance_ns: int = 0) -> np.ndarray | None:
        """T_target<-source (4, 4) at stamp_ns, or None when the frames are not connected or an
        edge on the chain has no sample close enough."""
        target, source = target.lstrip("/"), source.lstrip("/")
        if target == source:
            return np.eye(4)
        up_s = self._to_root(source, stamp_ns, tolerance_ns)
        up_t = self._to_root(target, stamp_ns, tolerance_ns)
        for frame, t_frame_source in up_s.items():  # nearest common ancestor first
            if frame in up_t:
                return np.linalg.inv(up_t[frame]) @ t_frame_source
        return None


# --------------------------------------------------------------------------------------------
# poses.csv
# --------------------------------------------------------------------------------------------

REQUIRED = ("frame", "stamp_ns", "x", "y", "yaw")
OPTIONAL = ("v", "omega")
ALIASES = {"x_m": "x", "y_m": "y", "yaw_rad": "yaw", "v_mps": "v", "omega_rps": "omega"}
#: The full transform world <- cloud frame, translation then quaternion (x, y, z, w).
FULL_POSE_COLUMNS = ("tx", "ty", "tz", "qx", "qy", "qz", "qw")
CLOUD_FRAME_COLUMN = "cloud_frame"
LOG_TIME_COLUMN = "log_time_ns"
# A poses table is text a user writes by hand: a file this large is not one.
MAX_POSES_BYTES = 256 * 2**20


@dataclasses.dataclass
class PosesTable:
    """A poses table in memory (T rows).

    - ``frames``: list of T file names (empty when the table has no ``frame`` column);
      ``stamps_ns``: (T,) int64.
    - ``poses``: (T, 3) float64 (x_m, y_m, yaw_rad), world frame.
    - ``v``, ``omega``: (T,) float64 logged commands (NaN where a cell was empty), or None when
      the column is absent.
    - ``full_poses``: (T, 4, 4) float64 world <- cloud frame, NaN for a row without one, or
      None when the columns are absent.
    - ``cloud_frames``: T frame_ids of the clouds, or empty when the column is absent.
    - ``log_times_ns``: (T,) int64 log times of the source messages, or None.
    """

    frames: list[str]
    stamps_ns: np.ndarray
    poses: np.ndarray
    v: np.ndarray | None = None
    omega: np.ndarray | None = None
    full_poses: np.ndarray | None = None
    cloud_frames: list[str] = dataclasses.field(default_factory=list)
    log_times_ns: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.stamps_ns = np.asarray(self.stamps_ns, dtype=np.int64).reshape(-1)
        n = len(self.stamps_ns)
        self.frames = list(self.frames)
        self.cloud_frames = list(self.cloud_frames)
        self.poses = np.asarray(self.poses, dtype=np.float64).reshape(-1, 3)
        if len(self.frames) not in (0, n) or len(self.poses) != n or len(self.cloud_frames) not in (0, n):
            raise ValueError(f"frames, stamps, poses and cloud frames must have the same length ({n})")
        for name in OPTIONAL:
            value = getattr(self, name)
            if value is not None:
                value = np.asarray(value, dtype=np.float64).reshape(-1)
                if len(value) != n:
                    raise ValueError(f"{name} must have length {n}")
                setattr(self, name, value)
        if self.full_poses is not None:
            self.full_poses = np.asarray(self.full_poses, dtype=np.float64).reshape(-1, 4, 4)
            if len(self.full_poses) != n:
                raise ValueError(f"full_poses must have length {n}")
        if self.log_times_ns is not None:
            self.log_times_ns = np.asarray(self.log_times_ns, dtype=np.int64).reshape(-1)
            if len(self.log_times_ns) != n:
                raise ValueError(f"log_times_ns must have length {n}")

    def __len__(self) -> int:
        return len(self.stamps_ns)

    @property
    def has_commands(self) -> bool:
        return self.v is not None and self.omega is not None

    def world_pose(self, row: int) -> np.ndarray:
        """(4, 4) world <- cloud frame of ``row``: the full transform when the row has one,
        else the planar pose (x, y, yaw) taken as the pose of the cloud's frame."""
        if self.full_poses is not None and np.all(np.isfinite(self.full_poses[row])):
            return self.full_poses[row].copy()
        return planar_pose(*self.poses[row])


def _number(path: Path, line: int, column: str, text: str, integer: bool = False) -> float | int:
    text = text.strip()
    try:
        if "_" in text:  # Python's int()/float() accept 1_000; a table must not
            raise ValueError(text)
        value: float | int = int(text) if integer else float(text)
    except ValueError:
        kind = "an integer" if integer else "a number"
        raise PosesError(path, f"row {line}: column {column!r} must be {kind}, got {text[:40]!r}") from None
    if not integer and not math.isfinite(value):
        raise PosesError(path, f"row {line}: column {column!r} must be finite, got {text[:40]!r}")
    if integer and not -(2**63) <= int(value) < 2**63:
        raise PosesError(path, f"row {line}: column {column!r} is outside the int64 range")
    return value


def _read_text(path: Path) -> str:
    try:
        with open(path, "rb") as fh:
            raw = fh.read(MAX_POSES_BYTES + 1)
    except FileNotFoundError:
        raise PosesError(path, "no such poses file") from None
    except OSError as exc:
        raise PosesError(path, f"cannot read: {exc.strerror or exc}") from None
    if len(raw) > MAX_POSES_BYTES:
        raise PosesError(path, f"larger than {MAX_POSES_BYTES // 2**20} MiB: not a poses table")
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise PosesError(path, f"not UTF-8 text (byte {exc.start})") from None


def read_poses(path: str | os.PathLike[str], require_frame: bool = True) -> PosesTable:
    """Read a poses CSV (see the module docstring); :class:`PosesError` on any bad content.

    With ``require_frame=False`` a table without a ``frame`` column is accepted and its
    ``frames`` list is empty (the caller pairs rows with files some other way).
    """
    path = Path(path)
    text = _read_text(path)
    try:
        rows = [
            (number, row)
            for number, row in enumerate(csv.reader(io.StringIO(text)), start=1)
            if row and any(cell.strip() for cell in row) and not row[0].lstrip().startswith("#")
        ]
    except csv.Error as exc:
        raise PosesError(path, f"not a CSV table ({exc})") from None
    if not rows:
        raise PosesError(path, f"empty poses table (need a header with {', '.join(REQUIRED)})")
    header = [ALIASES.get(cell.strip(), cell.strip()) for cell in rows[0][1]]
    known = REQUIRED + OPTIONAL + FULL_POSE_COLUMNS + (CLOUD_FRAME_COLUMN, LOG_TIME_COLUMN)
    duplicated = sorted({h for h in header if header.count(h) > 1 and h in known})
    if duplicated:
        raise PosesError(path, f"column(s) given twice (alias and name?): {', '.join(duplicated)}")
    needed = REQUIRED if require_frame else REQUIRED[1:]
    has_frame = "frame" in header
    missing = [name for name in needed if name not in header]
    if missing:
        raise PosesError(path, f"missing column(s) {', '.join(missing)} (header: {', '.join(header)[:200]})")
    full_present = [c for c in FULL_POSE_COLUMNS if c in header]
    if full_present and len(full_present) != len(FULL_POSE_COLUMNS):
        absent = [c for c in FULL_POSE_COLUMNS if c not in header]
        raise PosesError(path, f"has full-pose column(s) {', '.join(full_present)} but not {', '.join(absent)}")
    index = {name: header.index(name) for name in known if name in header}
    frames: list[str] = []
    stamps: list[int] = []
    poses: list[tuple[float, ...]] = []
    commands: dict[str, list[float]] = {name: [] for name in OPTIONAL if name in index}
    full: list[np.ndarray] | None = [] if full_present else None
    cloud_frames: list[str] = []
    log_times: list[int] | None = [] if LOG_TIME_COLUMN in index else None
    for line, row in rows[1:]:
        if len(row) < len(header):
            raise PosesError(path, f"row {line}: {len(row)} cells, the header has {len(header)}")
        frame = row[index["frame"]].strip() if has_frame else ""
        if has_frame and not frame:
            raise PosesError(path, f"row {line}: empty frame name")
        stamp = int(_number(path, line, "stamp_ns", row[index["stamp_ns"]], integer=True))
        if stamps and stamp <= stamps[-1]:
            raise PosesError(path, f"row {line}: stamp_ns {stamp} is not after the previous row's {stamps[-1]}")
        if has_frame:
            frames.append(frame)
        stamps.append(stamp)
        poses.append(tuple(float(_number(path, line, c, row[index[c]])) for c in ("x", "y", "yaw")))
        for name, values in commands.items():
            cell = row[index[name]].strip()
            values.append(math.nan if cell == "" else float(_number(path, line, name, cell)))
        if full is not None:
            full.append(_full_pose(path, line, [row[index[c]] for c in FULL_POSE_COLUMNS]))
        if CLOUD_FRAME_COLUMN in index:
            cloud_frames.append(row[index[CLOUD_FRAME_COLUMN]].strip())
        if log_times is not None:
            log_times.append(int(_number(path, line, LOG_TIME_COLUMN, row[index[LOG_TIME_COLUMN]], integer=True)))
    if not stamps:
        raise PosesError(path, "the poses table has a header but no rows")
    return PosesTable(
        frames=frames,
        stamps_ns=np.array(stamps, dtype=np.int64),
        poses=np.array(poses, dtype=np.float64),
        v=np.array(commands["v"]) if "v" in commands else None,
        omega=np.array(commands["omega"]) if "omega" in commands else None,
        full_poses=None if full is None else np.stack(full),
        cloud_frames=cloud_frames,
        log_times_ns=None if log_times is None else np.array(log_times, dtype=np.int64),
    )


def _full_pose(path: Path, line: int, cells: list[str]) -> np.ndarray:
    """The (4, 4) world <- cloud frame of one row's seven full-pose cells (NaN when all empty)."""
    if all(not c.strip() for c in cells):
        return np.full((4, 4), np.nan)
    values = [float(_number(path, line, name, cell)) for name, cell in zip(FULL_POSE_COLUMNS, cells, strict=True)]
    try:
        return pose_matrix(values[:3], values[3:])
    except ValueError:
        raise PosesError(path, f"row {line}: qx qy qz qw is not a rotation (zero quaternion)") from None


def _cell(value: float) -> str:
    # repr gives the shortest string that reads back to the same float: lossless round trip.
    return "" if math.isnan(value) else repr(float(value))


def _extra_cell(value: str | float) -> str:
    return value if isinstance(value, str) else _cell(value)


def write_poses(
    path: str | os.PathLike[str],
    table: PosesTable,
    extra_columns: Mapping[str, Sequence[str | float]] | None = None,
) -> None:
    """Write ``table`` as CSV atomically (floats written losslessly), with its optional
    columns (commands, cloud frames, log times, full poses) when the table has them.

    ``extra_columns``: more columns after the table's own, name -> one cell per row (floats
    written losslessly, strings as they are); :func:`read_poses` ignores them.
    """
    extra = dict(extra_columns or {})
    for name, cells in extra.items():
        if len(cells) != len(table):
            raise ValueError(f"extra column {name!r} has {len(cells)} cells for {len(table)} rows")
    named = bool(table.frames)
    header = list(REQUIRED if named else REQUIRED[1:]) + [name for name in OPTIONAL if getattr(table, name) is not None]
    if table.log_times_ns is not None:
        header.append(LOG_TIME_COLUMN)
    if table.cloud_frames:
        header.append(CLOUD_FRAME_COLUMN)
    if table.full_poses is not None:
        header += list(FULL_POSE_COLUMNS)
    header += list(extra)
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(header)
    for i in range(len(table)):
        row = ([table.frames[i]] if named else []) + [str(int(table.stamps_ns[i]))]
        row += [_cell(v) for v in table.poses[i]]
        for name in OPTIONAL:
            values = getattr(table, name)
            if values is not None:
                row.append(_cell(values[i]))
        if table.log_times_ns is not None:
            row.append(str(int(table.log_times_ns[i])))
        if table.cloud_frames:
            row.append(table.cloud_frames[i])
        if table.full_poses is not None:
            row += _full_pose_cells(table.full_poses[i])
        row += [_extra_cell(cells[i]) for cells in extra.values()]
        writer.writerow(row)
    atomic_write_text(path, buffer.getvalue())


def _full_pose_cells(pose: np.ndarray) -> list[str]:
    if not np.all(np.isfinite(pose)):
        return [""] * len(FULL_POSE_COLUMNS)
    return [_cell(v) for v in (*pose[:3, 3], *matrix_to_quaternion(pose[:3, :3]))]


__all__ = [
    "FULL_POSE_COLUMNS",
    "PosesTable",
    "TransformBuffer",
    "interpolate_pose",
    "matrix_to_quaternion",
    "planar_from_pose",
    "planar_pose",
    "pose_matrix",
    "quaternion_to_matrix",
    "read_poses",
    "slerp",
    "write_poses",
]
