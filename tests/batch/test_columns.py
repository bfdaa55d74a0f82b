"""The segments table kept as columns: the same table as one dict per row (how the rows are
defined in chain.segments_schema), with every null and NaN where a row-by-row build puts it."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pyarrow as pa
import pytest

from occlusion_cli.batch.chain import segments_schema
from occlusion_cli.batch.columns import GrowingColumn, SegmentColumns

CLASSES = ["box", "cylinder"]


def test_growing_column_holds_every_block_in_order():
    rng = np.random.default_rng(0)
    blocks = [rng.normal(size=(int(k), 3)) for k in rng.integers(0, 40, size=60)]
    column = GrowingColumn(np.float64, 3, capacity=4)
    for block in blocks:
        column.extend(block)
    assert np.array_equal(column.values(), np.concatenate(blocks))
    assert column.nbytes >= column.values().nbytes
    with pytest.raises(ValueError, match="shape"):
        column.extend(np.zeros((2, 4)))
    free = GrowingColumn(np.float64, -1)  # its width comes with the first block
    assert free.values().shape == (0,)
    free.extend(np.ones((2, 5)))
    free.extend(np.zeros((1, 5)))
    assert free.values().shape == (3, 5)


def _frame(ids, described, rng, pose=None):
    """A classified frame: clusters ``ids``; ``described`` of them have descriptors."""
    clusters = [SimpleNamespace(id=i, centroid=rng.normal(size=3).astype(np.float32), point_count=int(100 + i))
                for i in ids]
    k = len(described)
    probabilities = rng.dirichlet([1.0, 1.0], size=k)
    class_indices = np.argmax(probabilities, axis=1)
    found = SimpleNamespace(
        classes=tuple(CLASSES), segmentation=SimpleNamespace(clusters=clusters), ids=np.array(described, dtype=np.int64),
        vectors=rng.normal(size=(k, 4)), probabilities=probabilities, class_indices=class_indices,
        confidences=probabilities[np.arange(k), class_indices], labels=np.array(CLASSES)[class_indices])
    return SimpleNamespace(world_pose=pose), found


def _rows(index, cloud, found, completeness, assigned):
    """The frame's rows written out one by one, as the schema defines them."""
    rows = []
    for info in found.segmentation.clusters:
        c = np.asarray(info.centroid, dtype=np.float64)
        pose = cloud.world_pose
        p = c if pose is None else pose[:3, :3] @ c + pose[:3, 3]
        row = dict(frame_index=index, segment_id=info.id, n_points=info.point_count, centroid_x_m=c[0],
                   centroid_y_m=c[1], centroid_z_m=c[2], position_x_m=p[0], position_y_m=p[1], position_z_m=p[2],
                   object_id=None, track_role=None, merged_object_ids=None, completeness=None, descriptor=None,
                   label=None, confidence=None, prob_box=None, prob_cylinder=None, skipped=None)
        value = completeness.get(info.id)
        if value is not None and np.isfinite(value):
            row["completeness"] = value
        links = assigned.get(info.id, [])
        if links:
            row["track_role"] = links[0][1]
            if links[0][1] == "merge":
                row["merged_object_ids"] = [t for t, _ in links]
            else:
                row["object_id"] = links[0][0]
        where = [j for j, i in enumerate(found.ids) if i == info.id]
        if where:
            j = where[0]
            row.update(descriptor=list(found.vectors[j]), label=str(found.labels[j]),
                       confidence=found.confidences[j], prob_box=found.probabilities[j, 0],
                       prob_cylinder=found.probabilities[j, 1])
        else:
            row["skipped"] = "fewer than 50 points with valid features"
        rows.append(row)
    return rows


def _same(a, b) -> bool:
    """Equal values, NaN equal to NaN (Arrow's equality says a NaN differs from itself)."""
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, float) and isinstance(b, float) and np.isnan(a) and np.isnan(b):
        return True
    return type(a) is type(b) and a == b


def _parquet(table) -> bytes:
    import io

    import pyarrow.parquet as pq

    buffer = io.BytesIO()
    pq.write_table(table, buffer)
    return buffer.getvalue()


def test_segment_columns_give_the_row_by_row_table():
    rng = np.random.default_rng(4)
    pose = np.eye(4)
    pose[:3, :3] = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    pose[:3, 3] = [1.0, 2.0, 0.5]
    frames = [
        # (clusters, described, completeness, assigned)
        ([0, 1, 2], [0, 2], {0: 0.9, 1: float("nan"), 2: 1.0}, {0: [(5, "alone")], 2: [(6, "split")]}),
        ([], [], {}, {}),  # a frame with no segment adds no row
        ([3, 4], [3, 4], {3: float("inf")}, {3: [(5, "merge"), (7, "merge"), (8, "merge")], 4: [(7, "alone")]}),
        ([1], [], {1: 0.5}, {1: [(9, "alone")]}),  # only a skipped segment
    ]
    columns = SegmentColumns(CLASSES, min_points=50)
    expected = []
    kept = {5, 6, 8}  # tracks 7 and 9 were dropped as noise
    for index, (ids, described, completeness, assigned) in enumerate(frames):
        cloud, found = _frame(ids, described, rng, pose if index % 2 else None)
        if index == 2:
            found.vectors[0, 1] = np.nan  # a NaN in a descriptor stays a number, not a null
        columns.add_frame(index, cloud, found, completeness, assigned)
        expected += _rows(index, cloud, found, completeness, assigned)
    for row in expected:
        if row["object_id"] is not None and row["object_id"] not in kept:
            row["object_id"] = None
        if row["merged_object_ids"]:
            row["merged_object_ids"] = [t for t in row["merged_object_ids"] if t in kept]
    schema = segments_schema(CLASSES)
    table = columns.table(kept, schema)
    assert len(columns) == table.num_rows == 6
    reference = pa.Table.from_pylist(expected, schema=schema)
    assert table.schema == reference.schema
    for name in schema.names:  # column by column, so a failure names the column
        assert _same(table.column(name).to_pylist(), reference.column(name).to_pylist()), name
    assert _parquet(table) == _parquet(reference)  # and the files the batch writes, byte for byte
    rows = table.to_pylist()
    assert [r["object_id"] for r in rows] == [5, None, 6, None, None, None]
    assert rows[3]["merged_object_ids"] == [5, 8] and rows[3]["track_role"] == "merge"
    assert np.isnan(rows[3]["descriptor"][1]) and rows[1]["descriptor"] is None


def test_a_frame_of_other_classes_is_refused():
    cloud, found = _frame([0], [0], np.random.default_rng(0))
    found.classes = ("cylinder", "box")  # the same names in another order: codes would mislabel
    with pytest.raises(ValueError, match="classes"):
        SegmentColumns(CLASSES, min_points=50).add_frame(0, cloud, found, {}, {})


def test_an_empty_recording_gives_an_empty_table():
    schema = segments_schema(CLASSES)
    table = SegmentColumns(CLASSES, min_points=50).table(set(), schema)
    assert table.num_rows == 0 and table.schema == schema
