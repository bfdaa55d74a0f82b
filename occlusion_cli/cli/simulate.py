"""`occlude simulate`: make a named simulated dataset from a TOML recipe (datasets/*.toml)."""

from __future__ import annotations

import logging
import time
from pathlib import Path

import click

log = logging.getLogger(__name__)

# Files a previous `simulate` wrote, removed by --overwrite before writing again (so that a
# shorter run leaves no stale frames behind). Nothing else in the folder is touched.
_OWN_PATTERNS = ("frame_*.pcd", "*/*/view_*.pcd", "poses.csv", "views.csv", "ground_truth.csv",
                 "instances.csv", "run.json", "dataset.json", "run.mcap", "run.bag", "run_images.mcap")
_OWN_FOLDERS = ("run",)  # a rosbag2 recording (--record rosbag2), removed only when it is one


@click.command("simulate")
@click.option("--recipe", "recipe_path", required=True, type=click.Path(exists=True, dir_okay=False),
              help="Recipe TOML file (see datasets/README.md).")
@click.option("--seed", default=0, show_default=True, type=click.IntRange(min=0),
              help="Seed: same seed, same bytes; another seed, other instances and scenes.")
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False),
              help="Output folder (created).")
@click.option("--steps", default=None, type=click.IntRange(min=1),
              help="Number of frames of a run (overrides the recipe's [run] steps).")
@click.option("--width", default=None, type=click.IntRange(min=16), help="Image width in pixels (overrides [sensor]).")
@click.option("--height", default=None, type=click.IntRange(min=12), help="Image height in pixels (overrides [sensor]).")
@click.option("--mcap/--no-mcap", "write_mcap", default=False, show_default=True,
              help="Also write a run as OUT/run.mcap (ROS 2 PointCloud2 with label, Odometry, Twist, tf).")
@click.option("--record", "recordings", multiple=True, type=click.Choice(["bag", "rosbag2", "mcap-images"]),
              help="Also write a run as depth + colour images with CameraInfo, as an RGB-D driver records them: "
              "bag = OUT/run.bag (ROS 1), rosbag2 = OUT/run/ (.db3), mcap-images = OUT/run_images.mcap. Repeatable.")
@click.option("--depth-encoding", type=click.Choice(["16UC1", "32FC1"]), default="16UC1", show_default=True,
              help="Depth images of --record: 16UC1 millimetres (as drivers publish) or 32FC1 metres.")
@click.option("--overwrite", is_flag=True, help="Replace a dataset already in --out.")
def simulate(recipe_path: str, seed: int, out_dir: str, steps: int | None, width: int | None,
             height: int | None, write_mcap: bool, recordings: tuple[str, ...], depth_encoding: str,
             overwrite: bool) -> None:
    """Simulate a dataset: a circling robot run (PCD frames + poses.csv + ground truth) or
    isolated training views (OUT/<class>/<instance>/*.pcd). Prints a JSON summary."""
    from occlusion_cli.cli.output import echo_json
    from occlusion_cli.sim.recipe import load_recipe, make_dataset

    out = Path(out_dir)
    existing = [p for pattern in _OWN_PATTERNS for p in out.glob(pattern)] if out.is_dir() else []
    existing += [out / name for name in _OWN_FOLDERS if (out / name / "metadata.yaml").is_file()]
    if existing and not overwrite:
        raise click.UsageError(f"{out} already holds a dataset; pass --overwrite to replace it")
    recipe = load_recipe(recipe_path)
    for p in existing:
        if p.is_dir():
            import shutil

            shutil.rmtree(p)
        else:
            p.unlink()
    overrides = {k: v for k, v in (("width", width), ("height", height)) if v is not None}
    start = time.perf_counter()
    summary = make_dataset(recipe, seed, out, steps=steps, sensor_overrides=overrides, mcap=write_mcap,
                           recordings=recordings, depth_encoding=depth_encoding)
    log.info("simulated %s (seed %d) into %s in %.1f s", recipe.name, seed, out, time.perf_counter() - start)
    for key in ("sensor", "mount", "law", "sampling"):
        summary.pop(key, None)  # in run.json / dataset.json; keep stdout short
    echo_json({"out": str(out), **summary})
