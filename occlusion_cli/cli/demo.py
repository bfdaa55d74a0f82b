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
    """Simulate training views, train, circle an unseen cluster steered by the robot's own
    segmentation, classify and track every frame.

    Prints the occlusion study of the run: single-view accuracy, objects named by fusing the
    tracks' views after half and one full circle, and, as a control, after as many frames
    taken from the start pose; then each object's verdict. Writes figures to OUT/figures.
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
    click.echo("The occlusion study of the run (no ground truth in the loop: the robot steers by its own "
               "segmentation; objects are tracked and fused as `occlude classify --fuse` does; "
               "ground truth only scores):")
    click.echo()
    click.echo(format_table(summary["table"]["columns"], summary["table"]["rows"][:1]))
    click.echo()
    obj_rows = [[o["instance_id"], o["class"], "yes" if o["named_from_first_view"] else "no",
                 f"{o['views_named_correctly']}/{o['views_in_view']}", o["fused_class"] or "-", o["fused_views"],
                 o["angle_swept_deg"], "yes" if o["fused_correct"] else "no", o["still_fused_class"] or "-"]
                for o in summary["objects"]]
    click.echo(format_table(["object", "class", "first view", "named/in view", "fused (circle)", "views",
                             "angle deg", "fused ok", "still: fused"], obj_rows))
    click.echo()
    study = summary["study"]
    events = ", ".join(f"{k} {v}" for k, v in sorted(study["tracking_events"].items()))
    click.echo(f"tracks: {study['tracks']} confirmed ({events}); segments classified correctly: "
               f"{study['segments'][0]}/{study['segments'][1]}")
    click.echo(f"figures: {', '.join(summary['figures'])}")
