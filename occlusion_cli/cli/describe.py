"""`occlude describe DATASET --out TABLE.csv`: covariance descriptors of a dataset's segments.

DATASET is a ``DATASET/<class>/<instance>/*.pcd`` folder or a ``.toml`` scene manifest
(docs/classification.md). The table has one row per segment: ``id`` (row number), ``class``,
``group``, ``instance``, ``source`` and the d (d + 1) / 2 numbers ``v0 ...`` of its
log-Euclidean vector (45 for all nine features). A JSON summary goes to stdout. Also defines
the descriptor options shared by `train`.
"""

from __future__ import annotations

import csv
import io
import logging
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import click

log = logging.getLogger(__name__)


def descriptor_options(func: Callable[..., Any]) -> Callable[..., Any]:
    """The click options that define a :class:`DescriptorConfig`."""
    options = [
        click.option("--features", default="xyz,rgb,normals", show_default=True,
                     help="Per-point features: any of xyz, rgb, normals (or x, y, z, r, g, b, nx, ny, nz)."),
        click.option("--normalisation", type=click.Choice(["raw", "core"]), default="raw", show_default=True,
                     help="raw: metres, 0-255 colour (the paper); core: positions / largest |coordinate|, "
                     "colour / 255 (the authors' engine)."),
        click.option("--normal-method", type=click.Choice(["radius", "knn", "hybrid"]), default="radius",
                     show_default=True, help="Normal neighbourhood: all within radius, k nearest, or at most k within radius."),
        click.option("--normal-radius", type=click.FloatRange(min=0, min_open=True), default=0.03,
                     show_default=True, help="Normal neighbourhood radius, metres."),
        click.option("--normal-k", type=click.IntRange(min=3), default=30, show_default=True,
                     help="Neighbours for knn normals, or the cap for hybrid."),
    ]
    for option in reversed(options):
        func = option(func)
    return func


def config_from_options(features: str, normalisation: str, normal_method: str, normal_radius: float,
                        normal_k: int) -> Any:
    from occlusion_cli.errors import ConfigError
    from occlusion_cli.features.covariance import DescriptorConfig, parse_features
    from occlusion_cli.features.normals import NormalParams

    try:
        return DescriptorConfig(
            features=parse_features(features), normalisation=normalisation,
            normals=NormalParams(method=normal_method, radius_m=normal_radius, k=normal_k),
        )
    except ConfigError as exc:
        raise click.BadParameter(str(exc)) from None


def check_writable(path: Path, overwrite: bool) -> None:
    if path.exists() and not overwrite:
        raise click.UsageError(f"{path} exists; pass --overwrite to replace it")


def table_csv(table: Any) -> str:
    """The descriptor table as CSV text (see the module doc)."""
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    m = table.vectors.shape[1]
    writer.writerow(["id", "class", "group", "instance", "source"] + [f"v{i}" for i in range(m)])
    for k in range(len(table)):
        writer.writerow([k, table.classes[k], table.groups[k], table.instances[k], table.sources[k]]
                        + [repr(float(v)) for v in table.vectors[k]])
    return buffer.getvalue()


@click.command("describe")
@click.argument("dataset", type=click.Path(exists=True, path_type=Path))
@click.option("--out", "out_path", required=True, type=click.Path(dir_okay=False, path_type=Path),
              help="CSV file for the descriptor table.")
@descriptor_options
@click.option("--overwrite", is_flag=True, help="Replace an existing output file.")
def describe(dataset: Path, out_path: Path, features: str, normalisation: str, normal_method: str,
             normal_radius: float, normal_k: int, overwrite: bool) -> None:
    """Describe every segment of DATASET by its covariance descriptor (a CSV table)."""
    from occlusion_cli.cli.output import echo_json
    from occlusion_cli.io.atomic import atomic_write_text
    from occlusion_cli.learn.dataset import load_dataset

    check_writable(out_path, overwrite)
    config = config_from_options(features, normalisation, normal_method, normal_radius, normal_k)
    start = time.perf_counter()
    table = load_dataset(dataset, config)
    elapsed = time.perf_counter() - start
    atomic_write_text(out_path, table_csv(table))
    echo_json({
        "dataset": str(dataset),
        "out": str(out_path),
        "n_segments": len(table),
        "class_counts": table.class_counts(),
        "vector_length": config.vector_length,
        "descriptor": config.to_dict(),
        "seconds": round(elapsed, 3),
    })
