"""`occlude demo --out DIR`: the whole experiment on built-in simulated data (see demo.py)."""

from __future__ import annotations

import logging
from pathlib import Path

import click

log = logging.getLogger(__name__)


@click.command("demo")
@click.option("--out", "out_dir", default="demo-output", show_default=True,
              type=click.Path(file_okay=False, path_type=Path), help="Folder for everything the demo writes.")
@click.option("--seed", default=0, show_default=True, type=click.IntRange(min=0), help="Simulation seed (same seed, same bytes).")
@click.option("--steps", default=None, type=click.IntRange(min=1),
              help="Frames in the circling run (default: the recipe's).")
@click.option("--recipes", "recipes_dir", default=None, type=click.Path(exists=True, file_okay=False, path_type=Path),
              help="Folder holding the paper6 recipes (default: the repository's datasets/).")
@click.option("--json", "as_json", is_flag=True, help="Print the summary as JSON instead of tables.")
@click.option("--overwrite", is_flag=True, help="Reuse a non-empty --out folder, replacing what is there.")
def demo(out_dir: Path, seed: int, steps: int | None, recipes_dir: Path | None, as_json: bool,
         overwrite: bool) -> None:
    """Simulate training views, train, circle an unseen cluster, classify every frame.

    Prints per-frame accuracy and how many objects are named correctly from the first
    viewpoint versus after fusing the views of the whole circle, and, as a control, after
    fusing as many frames taken from the start pose; writes figures to OUT/figures.
    """
    import dataclasses
    import shutil

    from occlusion_cli.cli.output import echo_json, format_table
    from occlusion_cli.demo import DemoSettings, run_demo

    if out_dir.exists() and any(out_dir.iterdir()):
        if not overwrite:
            raise click.UsageError(f"{out_dir} is not empty; pass --overwrite to replace its contents")
        shutil.rmtree(out_dir)
    settings = DemoSettings(seed=seed, steps=steps)
    if recipes_dir is not None:
        settings = dataclasses.replace(settings, recipes_dir=recipes_dir)
    summary = run_demo(out_dir, settings, progress=lambda m: log.info("%s", m))
    if as_json:
        echo_json(summary)
        return
    rows = [[f["frame"], round(f["angle_deg"], 1), f["objects_visible"], f["segments"], f["segments_correct"],
             "-" if f["segments"] == 0 else round(f["accuracy"], 3), f["objects_named"]]
            for f in summary["per_frame"]]
    click.echo(format_table(["frame", "angle_deg", "in_view", "segments", "correct", "accuracy", "named"], rows))
    click.echo()
    obj_rows = [[o["instance_id"], o["class"], "yes" if o["named_from_first_view"] else "no",
                 o["views_named_correctly"], o["views_segmented"], o["fused_class"] or "-",
                 "yes" if o["fused_correct"] else "no"] for o in summary["objects"]]
    click.echo(format_table(["object", "class", "first_view", "views_right", "views_seen", "fused", "fused_ok"],
                            obj_rows))
    click.echo()
    n = summary["objects_total"]
    acc = summary["segment_accuracy_over_run"]
    click.echo(f"segment accuracy over the run: {'-' if acc is None else f'{acc:.3f}'} "
               f"({summary['frames']} frames, {summary['angle_swept_deg']:.0f} deg swept)")
    click.echo(f"objects named from the first viewpoint: {summary['objects_named_from_first_view']}/{n}; "
               f"in a single view on average: {summary['objects_named_in_mean_single_view']:.2f}/{n}; "
               f"after fusing the circle: {summary['objects_named_after_fusing_the_circle']}/{n}")
    control = summary["static_control"]
    click.echo(f"control, {control['frames']} frames from the start pose: "
               f"{control['objects_named_in_mean_single_view']:.2f}/{n} in a single view on average, "
               f"{control['objects_named_after_fusing_all_frames']}/{n} after fusing them all")
    click.echo(f"figures: {', '.join(summary['figures'])}")
