"""Reading point clouds from MCAP: occlude's reader against the mcap library's own decoding.

Baseline (same run, same files): ``mcap.reader.make_reader(...).iter_decoded_messages()`` with
``mcap-ros2-support`` / ``mcap-ros1-support`` decoders, then the point blob viewed as a numpy
structured array and x, y, z copied out — the obvious way to do it with the official libraries.
occlude: ``MCAPReader(path, read_poses=False)`` (its own CDR / ROS 1 parsers, per-chunk reading)
producing full :class:`PointCloud` objects (all fields).

Prints a table: median wall time over repeats, clouds, points, ratio baseline / occlude, and the
peak traced Python memory of one pass (tracemalloc) against the file size.

    python benchmarks/bench_mcap_read.py [--repeats 5]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tarfile
import tempfile
import time
import tracemalloc
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
DATA = ROOT.parent / "shared" / "data" / "mcap"
sys.path.insert(0, str(ROOT))

from occlusion_cli.io.mcap import MCAPReader  # noqa: E402
from occlusion_cli.io.pointcloud2 import PointField, layout_dtype  # noqa: E402


def baseline(path: Path) -> tuple[int, int]:
    from mcap.reader import make_reader
    from mcap_ros1.decoder import DecoderFactory as D1
    from mcap_ros2.decoder import DecoderFactory as D2

    clouds = points = 0
    with open(path, "rb") as fh:
        reader = make_reader(fh, decoder_factories=[D1(), D2()])
        for schema, _, _, msg in reader.iter_decoded_messages():
            if not schema.name.endswith("PointCloud2"):
                continue
            fields = [PointField(f.name, f.offset, f.datatype, f.count) for f in msg.fields]
            rec = np.frombuffer(msg.data, dtype=layout_dtype(fields, msg.point_step, msg.is_bigendian))
            xyz = np.stack([rec["x"], rec["y"], rec["z"]], axis=1)
            clouds += 1
            points += len(xyz)
    return clouds, points


def occlude(path: Path) -> tuple[int, int]:
    clouds = points = 0
    for cloud in MCAPReader(path, read_poses=False):
        clouds += 1
        points += len(cloud)
    return clouds, points


def timed(fn, path: Path, repeats: int) -> tuple[float, tuple[int, int]]:
    times, result = [], (0, 0)
    for _ in range(repeats):
        t0 = time.perf_counter()
        result = fn(path)
        times.append(time.perf_counter() - t0)
    return statistics.median(times), result


def peak_mb(fn, path: Path) -> float:
    tracemalloc.start()
    try:
        fn(path)
        return tracemalloc.get_traced_memory()[1] / 1e6
    finally:
        tracemalloc.stop()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        with tarfile.open(DATA / "rosbag2_2023_08_05-16_08_51.tar.xz") as tar:
            tar.extractall(tmp, filter="data")
        files = [DATA / "ouster_os1_64_ros1.mcap", DATA / "ouster_os1_64_ros2_derived.mcap",
                 next(Path(tmp).rglob("*.mcap"))]
        header = f"{'file':<42} {'MB':>6} {'clouds':>6} {'points':>10} {'mcap lib s':>10} {'occlude s':>10} {'ratio':>6} {'peak MB lib':>11} {'peak MB occ':>11}"
        print(header)
        print("-" * len(header))
        for path in files:
            t_base, r_base = timed(baseline, path, args.repeats)
            t_occ, r_occ = timed(occlude, path, args.repeats)
            assert r_base == r_occ, (r_base, r_occ)
            print(f"{path.name:<42} {path.stat().st_size / 1e6:>6.1f} {r_occ[0]:>6} {r_occ[1]:>10} "
                  f"{t_base:>10.3f} {t_occ:>10.3f} {t_base / t_occ:>6.1f} "
                  f"{peak_mb(baseline, path):>11.1f} {peak_mb(occlude, path):>11.1f}")


if __name__ == "__main__":
    main()
