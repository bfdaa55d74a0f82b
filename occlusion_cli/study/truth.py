"""The ground truth of a labeled recording: which object each point is, and of which class.

A labeled recording is any input ``open_frames`` reads (a folder of PCD frames with poses.csv,
or an MCAP recording) whose clouds carry a per-point instance field (``label`` by default:
the instance id, 0 = no object), plus a table of the instances' classes, found in order:

1. ``--instances FILE`` (CSV with columns ``instance_id``, ``class_name``);
2. ``instances.csv`` in the recording's folder (or beside the ``.mcap``), as the simulator
   writes it;
3. the MCAP metadata record ``occlude`` (key ``instances``: JSON object id -> class name), as
   ``occlude simulate --mcap`` writes it.

Visible fraction of an object in a frame: from ``ground_truth.csv`` beside the frames when
present (the simulator's: visible pixels / pixels it covers rendered alone from the same pose);
otherwise estimated from the labels alone as the object's labeled points times their squared
median range (the image area they would cover at 1 m), over the largest such value the object
reaches in the recording. The estimate is 1 in the object's best view, so it tells partial
views from whole ones only as far as the recording holds a whole one.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import os
from pathlib import Path

from occlusion_cli.errors import InputError


@dataclasses.dataclass(frozen=True)
class GroundTruth:
    """``instances``: instance id -> class name; ``visible``: (frame index, instance id) ->
    visible fraction, or None when the recording has no ground_truth.csv; ``field``: the
    per-point instance field."""

    instances: dict[int, str]
    visible: dict[tuple[int, int], float] | None
    field: str = "label"
    source: str = ""


def _read_csv(path: Path) -> list[dict[str, str]]:
    with open(path, newline="", encoding="utf-8") as handle:
        return list(csv.DictReader(line for line in handle if not line.lstrip().startswith("#")))


def read_instances(path: str | os.PathLike[str]) -> dict[int, str]:
    """instance id -> class name from a CSV with ``instance_id`` and ``class_name`` columns."""
    p = Path(path)
    try:
        rows = _read_csv(p)
    except OSError as exc:
        raise InputError(p, f"cannot read the instance table: {exc.strerror or exc}") from None
    out: dict[int, str] = {}
    for line, row in enumerate(rows, start=2):
        try:
            instance = int(row["instance_id"])
            name = str(row["class_name"]).strip()
        except (KeyError, TypeError, ValueError):
            raise InputError(p, f"row {line}: needs a whole instance_id and a class_name") from None
        if instance <= 0 or not name:
            raise InputError(p, f"row {line}: instance_id must be > 0 (0 means no object) and class_name set")
        out[instance] = name
    if not out:
        raise InputError(p, "the instance table lists no instances")
    return out


def _mcap_instances(path: Path) -> dict[int, str] | None:
    import struct

    from occlusion_cli.errors import OccludeError
    from occlusion_cli.io.mcap import McapContainer

    try:
        with McapContainer(path) as container:
            for record in container.iter_metadata():
                if record.name == "occlude" and "instances" in record.metadata:
                    return {int(k): str(v) for k, v in json.loads(record.metadata["instances"]).items()}
    except (OccludeError, ValueError, struct.error, OSError, TypeError):
        return None
    return None


def load_ground_truth(recording: str | os.PathLike[str], instances: str | os.PathLike[str] | None = None,
                      field: str = "label") -> GroundTruth:
    """The :class:`GroundTruth` of ``recording`` (see the module doc); :class:`InputError`
    naming the recording when no instance table is found."""
    rec = Path(recording)
    folder = rec if rec.is_dir() else rec.parent
    if instances is not None:
        table, source = read_instances(instances), str(instances)
    elif (folder / "instances.csv").is_file():
        table, source = read_instances(folder / "instances.csv"), str(folder / "instances.csv")
    else:
        found = _mcap_instances(rec) if rec.is_file() else None
        if not found:
            raise InputError(rec, "no instance classes: pass --instances FILE (CSV instance_id,class_name) or put "
                             "instances.csv beside the frames")
        table, source = found, f"{rec} (metadata)"
    visible = None
    gt = folder / "ground_truth.csv"
    if gt.is_file():
        visible = {}
        for line, row in enumerate(_read_csv(gt), start=2):
            try:
                visible[(int(row["frame"]), int(row["instance_id"]))] = float(row["visible_fraction"])
            except (KeyError, TypeError, ValueError):
                raise InputError(gt, f"row {line}: needs frame, instance_id and visible_fraction") from None
    return GroundTruth(table, visible, field, source)
