"""Fuzzing occlude's readers: damaged copies of real files through the PCD, MCAP and model
readers, with every outcome, the peak memory and the time of each case checked.

Seeds are the real files of ``../shared/data`` (PCD files as they are; MCAP recordings as small
derived copies that keep the real schemas, messages and the first points of each cloud, once
chunked with zstd and CRCs as writers store them, once uncompressed without CRCs so damage
reaches the record parsers and decoders; a model file trained on real mOSD segments). A case
applies a few operations to a seed: byte flips and sets, cuts, inserted or deleted runs, extreme
values written over 4- or 8-byte integers (lengths, counts, sizes), duplicated ranges, PCD
header tokens replaced, model manifest values replaced by values of the wrong type.

What must hold for every case (:func:`problems_of`): the reader returns a result or raises the
project's typed error (an ``OccludeError``) whose message is one line starting with the file's
path, with no raw numpy warning on the way; the peak traced memory stays under
``MEMORY_FACTOR`` x the file's size plus ``ALLOWANCE_BYTES``; and (checked here, not in the
tests) it takes at most a few seconds.

The CI tests (tests/io/test_fuzz_readers.py) drive the same operations with hypothesis at a
fixed budget; this script runs many more, by hand:

    python benchmarks/fuzz_readers.py [--cases 5000] [--seed 14] [--large]

``--large`` adds the full-size real files as seeds (the 2-4 MB Ouster recordings, VGA PCD
frames). Prints, per reader and seed: cases, results, typed errors, other outcomes (must be 0),
the largest peak memory relative to the bound, and the slowest case.
"""

from __future__ import annotations

import argparse
import dataclasses
import io
import json
import logging
import os
import random
import struct
import sys
import tempfile
import time
import tracemalloc
import warnings
import zipfile
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

#: A reader may use this many times the file's size...
MEMORY_FACTOR = 10
#: ... plus this fixed allowance (one decoded message's arrays, one parse block, the decoders'
#: own buffers, interpreter noise). docs/errors.md states the same numbers.
ALLOWANCE_BYTES = 32 * 2**20
#: A case slower than this is reported (the guarantee is "a few seconds").
SLOW_SECONDS = 3.0

READERS = ("pcd", "mcap", "model")

# Values written over integers: the ones that break length and count arithmetic.
EXTREMES = (0, 1, 2, 7, 8, 255, 256, 4095, 65535, 65536, 2**31 - 1, 2**31, 2**32 - 1, 2**32,
            2**40, 2**62, 2**63 - 1, 2**63, 2**64 - 1)
# Tokens put into PCD headers.
PCD_TOKENS = ("0", "1", "-1", "3", "8", "16", "4294967295", "99999999999999999999", "1e400", "nan", "inf",
              "F", "U", "I", "X", "ascii", "binary", "binary_compressed", "x", "rgb", "_", "", "1_0", "0x10")
# Values put into model manifests: wrong types, extremes, deep and long structures.
JSON_VALUES: tuple[Any, ...] = (None, True, 0, -1, 2**70, 1e308, "", "x" * 1000, [], [1, 2], {}, {"a": [1]},
                                [[[[[[[[[[]]]]]]]]]], "LogEuclideanSVC", [["box", "big"]], {"shape": [2**40], "dtype": "float64"},
                                {"shape": [1, 1], "dtype": "complex128"}, "float64", [0, 0], "balanced")


# --------------------------------------------------------------------------------------------
# Seeds
# --------------------------------------------------------------------------------------------


def pcd_seeds(data: Path, large: bool = False) -> list[tuple[str, bytes]]:
    """Real PCD files, byte for byte: every encoding (ascii, binary, binary_compressed)."""
    names = ["pcl/curve_close.pcd", "pcl/bun0.pcd", "pcl/colored_cloud.pcd", "pcl/milk_color.pcd"]
    if large:
        names += ["lidar/velodyne_vlp16_mixed_fields.pcd", "pcl/office1.pcd", "mosd/learn0.pcd"]
    return [(Path(n).name, (data / n).read_bytes()) for n in names]


def _small_copy(source: Path, *, points: int, compressed: bool, per_topic: int = 3,
                max_message: int = 16384) -> bytes:
    """A small MCAP with the real schemas and messages of ``source``: at most ``per_topic``
    messages per channel, clouds cut to their first ``points`` points (one row), other
    messages larger than ``max_message`` bytes (images, packets) left out. Chunked with zstd
    and CRCs (``compressed``) or uncompressed without any CRC."""
    from mcap.reader import make_reader
    from mcap.writer import CompressionType, Writer
    from mcap_ros1.decoder import DecoderFactory as Ros1Decoders
    from mcap_ros2.decoder import DecoderFactory as Ros2Decoders
    from mcap_ros2.writer import Writer as Ros2Writer

    out = io.BytesIO()
    factories = [Ros1Decoders(), Ros2Decoders()]
    decoders: dict[int, Any] = {}

    def decode(schema: Any, channel: Any, data: bytes) -> Any:
        if channel.id not in decoders:
            decoders[channel.id] = next(d for f in factories
                                        if (d := f.decoder_for(channel.message_encoding, schema)) is not None)
        return decoders[channel.id](data)

    with open(source, "rb") as fh:
        reader = make_reader(fh)
        profile = reader.get_header().profile
        compression = CompressionType.ZSTD if compressed else CompressionType.NONE
        kept: dict[str, int] = {}
        if profile == "ros2":
            w2 = Ros2Writer(out, compression=compression, enable_crcs=compressed, chunk_size=2048)
            registered: dict[int, Any] = {}
            for schema, channel, message in reader.iter_messages():
                cloud = schema is not None and schema.name.endswith("PointCloud2")
                if kept.get(channel.topic, 0) >= per_topic or schema is None or (
                        not cloud and len(message.data) > max_message):
                    continue
                kept[channel.topic] = kept.get(channel.topic, 0) + 1
                decoded = decode(schema, channel, message.data)
                if schema.id not in registered:
                    registered[schema.id] = w2.register_msgdef(schema.name, schema.data.decode())
                if schema.name.endswith("PointCloud2"):
                    _crop(decoded, points)
                w2.write_message(channel.topic, registered[schema.id], decoded, log_time=message.log_time,
                                 publish_time=message.publish_time)
            w2.finish()
        else:
            w = Writer(out, compression=compression, enable_crcs=compressed, chunk_size=2048)
            w.start(profile=profile, library="occlude fuzz seed")
            schemas: dict[int, int] = {}
            channels: dict[int, int] = {}
            for schema, channel, message in reader.iter_messages():
                cloud = schema is not None and schema.name.endswith("PointCloud2")
                if kept.get(channel.topic, 0) >= per_topic or schema is None or (
                        not cloud and len(message.data) > max_message):
                    continue
                kept[channel.topic] = kept.get(channel.topic, 0) + 1
                if schema.id not in schemas:
                    schemas[schema.id] = w.register_schema(schema.name, schema.encoding, schema.data)
                if channel.id not in channels:
                    channels[channel.id] = w.register_channel(channel.topic, channel.message_encoding, schemas[schema.id])
                data = message.data
                if schema.name.endswith("PointCloud2"):
                    decoded = decode(schema, channel, message.data)
                    _crop(decoded, points)
                    buf = io.BytesIO()
                    decoded.serialize(buf)
                    data = buf.getvalue()
                w.add_message(channels[channel.id], log_time=message.log_time, data=data,
                              publish_time=message.publish_time)
            w.finish()
    return out.getvalue()


def _crop(cloud: Any, points: int) -> None:
    width = min(points, cloud.width * cloud.height)
    cloud.height, cloud.width = 1, width
    cloud.row_step = width * cloud.point_step
    cloud.data = bytes(cloud.data[: cloud.row_step])


def mcap_seeds(data: Path, large: bool = False, rosbag2: Path | None = None) -> list[tuple[str, bytes]]:
    """Small derived copies of the real recordings (see :func:`_small_copy`); ``large`` adds
    the real Ouster files themselves. ``rosbag2``: the unpacked rosbag2 .mcap, when at hand."""
    out = []
    sources = {"ouster-ros1": data / "mcap/ouster_os1_64_ros1.mcap",
               "ouster-ros2": data / "mcap/ouster_os1_64_ros2_derived.mcap"}
    if rosbag2 is not None:
        sources["rosbag2"] = rosbag2
    for stem, src in sources.items():
        out.append((f"{stem}-zstd", _small_copy(src, points=24, compressed=True)))
        out.append((f"{stem}-raw", _small_copy(src, points=24, compressed=False)))
    if large:
        out += [(src.name, src.read_bytes()) for src in list(sources.values())[:2]]
    return out


def model_seeds(data: Path, work: Path) -> list[tuple[str, bytes]]:
    """A model file trained on real mOSD segments (boxes of learn0 against the cylinders of
    learn33, ground-truth labels, xyz + normals descriptors)."""
    import numpy as np

    from occlusion_cli.features.covariance import DescriptorConfig, describe
    from occlusion_cli.io.pcd import read_pcd
    from occlusion_cli.learn.estimator import LogEuclideanSVC
    from occlusion_cli.learn.modelfile import save_model, training_set_sha256

    config = DescriptorConfig(features="xyz,normals")
    vectors, names = [], []
    for scene, kind in (("mosd/learn0.pcd", "box"), ("mosd/learn33.pcd", "cylinder")):
        cloud = read_pcd(data / scene)
        label = cloud.field("label").astype(np.int64)
        labels = np.where(label >= 10, label, -1)
        ids, vecs = describe(cloud, labels, config, normal_support=labels >= 0)
        vectors.append(vecs)
        names += [kind] * len(ids)
    X, y = np.vstack(vectors), np.array(names)
    out = []
    for probability in (False, True):
        path = work / f"model-{probability}.npz"
        estimator = LogEuclideanSVC(probability=probability, probability_cv=2, random_state=0).fit(X, y)
        save_model(path, estimator, config, training_set_sha256(X, y))
        out.append((path.name, path.read_bytes()))
    return out


# --------------------------------------------------------------------------------------------
# Mutations
# --------------------------------------------------------------------------------------------

Op = tuple[str, float, int]  # (operation, position as a fraction of the file, value)
BYTE_OPS = ("flip", "byte", "cut", "delete", "insert", "int32", "int64", "dup")
EXTRA_OPS = {"pcd": ("token", "token"), "mcap": (), "model": ("json", "json")}


def apply_ops(reader: str, data: bytes, ops: Sequence[Op]) -> bytes:
    """The seed ``data`` after ``ops`` (deterministic: the same ops give the same bytes)."""
    buf = bytearray(data)
    for op, where, value in ops:
        if op == "json":
            buf = bytearray(_mutate_manifest(bytes(buf), where, value))
            continue
        if op == "token":
            buf = bytearray(_mutate_pcd_header(bytes(buf), where, value))
            continue
        if not buf:
            continue
        pos = min(int(where * len(buf)), len(buf) - 1)
        if op == "flip":
            buf[pos] ^= value % 255 + 1
        elif op == "byte":
            buf[pos] = value % 256
        elif op == "cut":
            del buf[pos:]
        elif op == "delete":
            del buf[pos : pos + 1 + value % 64]
        elif op == "insert":
            buf[pos:pos] = bytes((value * 7 + k) % 256 for k in range(1 + value % 64))
        elif op in ("int32", "int64"):
            width = 4 if op == "int32" else 8
            number = EXTREMES[value % len(EXTREMES)] % (1 << (8 * width))
            buf[pos : pos + width] = struct.pack("<I" if width == 4 else "<Q", number)
        elif op == "dup":
            n = 1 + value % 256
            src = buf[pos : pos + n]
            at = (pos * 31 + value) % len(buf)
            buf[at:at] = src
    return bytes(buf)


def _mutate_pcd_header(data: bytes, where: float, value: int) -> bytes:
    end = data.find(b"DATA")
    end = data.find(b"\n", end) + 1 if end >= 0 else min(len(data), 400)
    header = data[:end].decode("latin-1").split(" ")
    if not header:
        return data
    k = int(where * len(header)) % len(header)
    token = PCD_TOKENS[value % len(PCD_TOKENS)]
    tail = "\n" if header[k].endswith("\n") else ""
    lead = header[k].split("\n")[0] + "\n" if "\n" in header[k][:-1] else ""
    header[k] = lead + token + tail
    return " ".join(header).encode("latin-1") + data[end:]


def _mutate_manifest(data: bytes, where: float, value: int) -> bytes:
    """Replace one value of the model manifest (any depth) and re-zip: damage the CRCs cannot
    catch, which only the manifest's type checks can."""
    import numpy as np

    try:
        with zipfile.ZipFile(io.BytesIO(data)) as z:
            members = {n: z.read(n) for n in z.namelist()}
        raw = np.lib.format.read_array(io.BytesIO(members["manifest.npy"]))
        manifest = json.loads(raw.tobytes().decode())
    except Exception:  # already damaged beyond a manifest: leave it
        return data
    paths = list(_json_paths(manifest))
    path = paths[int(where * len(paths)) % len(paths)]
    replacement = JSON_VALUES[value % len(JSON_VALUES)]
    target = manifest
    for key in path[:-1]:
        target = target[key]
    target[path[-1]] = replacement
    text = json.dumps(manifest).encode()
    buf = io.BytesIO()
    np.lib.format.write_array(buf, np.frombuffer(text, dtype=np.uint8))
    members["manifest.npy"] = buf.getvalue()
    out = io.BytesIO()
    with zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as z:
        for name, member in members.items():
            z.writestr(name, member)
    return out.getvalue()


def _json_paths(value: Any, prefix: tuple = ()):  # type: ignore[no-untyped-def]
    if isinstance(value, dict):
        for k, v in value.items():
            yield (*prefix, k)
            yield from _json_paths(v, (*prefix, k))
    elif isinstance(value, list):
        for i, v in enumerate(value[:8]):
            yield (*prefix, i)
            yield from _json_paths(v, (*prefix, i))


def random_ops(reader: str, rng: random.Random) -> list[Op]:
    choices = BYTE_OPS + EXTRA_OPS[reader]
    return [(rng.choice(choices), rng.random(), rng.randrange(2**16)) for _ in range(rng.randint(1, 4))]


# --------------------------------------------------------------------------------------------
# One case
# --------------------------------------------------------------------------------------------


@dataclasses.dataclass
class Outcome:
    """``kind``: "ok", "error" (a typed error) or "bug" (anything else); ``message``;
    ``peak_bytes`` (tracemalloc); ``seconds`` (wall) and ``cpu_seconds``."""

    kind: str
    message: str
    peak_bytes: int
    seconds: float
    cpu_seconds: float
    warnings: list[str] = dataclasses.field(default_factory=list)


def _read_pcd(path: Path) -> None:
    from occlusion_cli.io.pcd import read_pcd

    read_pcd(path)


def _read_mcap(path: Path) -> None:
    from occlusion_cli.errors import OccludeError
    from occlusion_cli.io.mcap import MCAPReader, summarize_mcap

    with MCAPReader(path) as reader:
        for _ in reader:
            pass
    summarize_mcap(path)
    try:
        tolerant = MCAPReader(path, skip_bad=True)
    except OccludeError:
        return
    with tolerant:  # skip_bad: once open, damage is recorded, never raised
        for _ in tolerant:
            pass


def _read_model(path: Path) -> None:
    from occlusion_cli.learn.modelfile import load_model

    load_model(path)


READ: dict[str, Callable[[Path], None]] = {"pcd": _read_pcd, "mcap": _read_mcap, "model": _read_model}


def run_case(reader: str, path: Path) -> Outcome:
    """Read ``path`` with ``reader``, measuring peak traced memory and time."""
    from occlusion_cli.errors import OccludeError

    tracemalloc.start()
    wall, cpu = time.perf_counter(), time.process_time()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", RuntimeWarning)  # numpy's raw warnings would reach stderr
        try:
            READ[reader](path)
            kind, message = "ok", ""
        except OccludeError as exc:
            kind, message = "error", str(exc)
        except Exception as exc:  # noqa: BLE001 - exactly what the fuzzing looks for
            kind, message = "bug", f"{type(exc).__name__}: {exc}"
        finally:
            peak = tracemalloc.get_traced_memory()[1]
            tracemalloc.stop()
    seen = [f"{w.category.__name__}: {w.message}" for w in caught if issubclass(w.category, RuntimeWarning)]
    return Outcome(kind, message, peak, time.perf_counter() - wall, time.process_time() - cpu, seen)


def memory_bound(size: int) -> int:
    return MEMORY_FACTOR * size + ALLOWANCE_BYTES


def problems_of(outcome: Outcome, path: Path, size: int) -> list[str]:
    """What is wrong with a case's outcome (empty when it is as guaranteed)."""
    out = []
    if outcome.kind == "bug":
        out.append(f"not a typed error: {outcome.message[:300]}")
    if outcome.kind == "error" and (not outcome.message.startswith(str(path)) or "\n" in outcome.message):
        out.append(f"error not one line naming the file: {outcome.message[:300]!r}")
    if outcome.warnings:
        out.append(f"a raw warning on stderr: {outcome.warnings[0][:200]}")
    if outcome.peak_bytes > memory_bound(size):
        out.append(f"peak {outcome.peak_bytes} bytes > {MEMORY_FACTOR} x {size} + {ALLOWANCE_BYTES}")
    return out


# --------------------------------------------------------------------------------------------
# The large run
# --------------------------------------------------------------------------------------------


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--cases", type=int, default=5000, help="cases per reader")
    parser.add_argument("--seed", type=int, default=14)
    parser.add_argument("--large", action="store_true", help="add the full-size real files as seeds")
    parser.add_argument("--readers", default=",".join(READERS))
    parser.add_argument("--rosbag2", type=Path, default=None,
                        help="the unpacked rosbag2 .mcap (its tar.xz is in ../shared/data/mcap) as one more MCAP seed")
    parser.add_argument("--only-large", action="store_true", help="with --large: the full-size seeds only")
    args = parser.parse_args(argv)
    logging.getLogger("occlusion_cli").setLevel(logging.ERROR)  # damage warnings: thousands
    logging.getLogger("rosout").setLevel(logging.CRITICAL)  # genpy's note on undecodable text
    try:
        os.sched_setaffinity(0, {0})  # one core: the times below are comparable
    except (AttributeError, OSError):
        pass
    data = Path(os.environ.get("OCCLUDE_SHARED_DATA", ROOT.parent / "shared" / "data"))
    rng = random.Random(args.seed)
    failures = 0
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        seeds = {"pcd": pcd_seeds(data, args.large), "mcap": mcap_seeds(data, args.large, args.rosbag2),
                 "model": model_seeds(data, work)}
        if args.only_large:
            small = {name for name, _ in pcd_seeds(data) + mcap_seeds(data, False, args.rosbag2)}
            seeds = {k: [(n, b) for n, b in v if n not in small] for k, v in seeds.items() if k != "model"}
        print(f"{'reader':<6} {'seed':<24} {'bytes':>9} {'cases':>6} {'ok':>6} {'typed':>6} {'other':>5} "
              f"{'max mem/bound':>13} {'max s':>6} {'max cpu s':>9}")
        for reader in [r for r in args.readers.split(",") if seeds.get(r)]:
            per_seed = max(1, args.cases // len(seeds[reader]))
            for name, seed in seeds[reader]:
                stats = {"ok": 0, "error": 0, "bug": 0}
                worst_mem, worst_s, worst_cpu = 0.0, 0.0, 0.0
                path = work / f"case.{ 'npz' if reader == 'model' else reader}"
                for _ in range(per_seed):
                    data_case = apply_ops(reader, seed, random_ops(reader, rng))
                    path.write_bytes(data_case)
                    outcome = run_case(reader, path)
                    stats[outcome.kind] += 1
                    worst_mem = max(worst_mem, outcome.peak_bytes / memory_bound(len(data_case)))
                    worst_s, worst_cpu = max(worst_s, outcome.seconds), max(worst_cpu, outcome.cpu_seconds)
                    problems = problems_of(outcome, path, len(data_case))
                    if outcome.seconds > SLOW_SECONDS:
                        problems.append(f"slow: {outcome.seconds:.1f} s")
                    if problems:
                        failures += 1
                        keep = work.parent / f"occlude-fuzz-{reader}-{failures}.bin"
                        keep.write_bytes(data_case)
                        print(f"  FAIL {reader} {name}: {'; '.join(problems)} (case kept as {keep})")
                print(f"{reader:<6} {name:<24} {len(seed):>9} {per_seed:>6} {stats['ok']:>6} {stats['error']:>6} "
                      f"{stats['bug']:>5} {worst_mem:>13.3f} {worst_s:>6.2f} {worst_cpu:>9.2f}", flush=True)
    print(f"\nbound: {MEMORY_FACTOR} x file size + {ALLOWANCE_BYTES // 2**20} MiB; cases failing any check: {failures}")
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
