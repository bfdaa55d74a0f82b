"""`occlude study`: the occlusion study on labeled recordings or simulated runs (docs/study.md).

    occlude study RUN... --model M --out DIR [--static RUN...]      a user's labeled recordings
    occlude study --simulate RECIPE --seeds 0-9 --model M --out DIR  simulated runs + controls
    occlude study --simulate RECIPE --seeds 0-2 --what-if "k_v=0.25;d0_m=1.3" --model M --out DIR

Prints the study table (or ``--json``); writes study.json, object_frames.csv, objects.csv and
figures/*.png into DIR (what_if.json for a what-if).
"""

from __future__ import annotations

import logging
from pathlib import Path

import click

from occlusion_cli.cli.options import segment_options
from occlusion_cli.segment.params import SegmentParams

log = logging.getLogger(__name__)

HELD_OUT_FROM = 1000  # seeds from here on are kept for the held-out evaluation


def parse_seeds(text: str) -> list[int]:
    """``"0-4,7"`` -> [0, 1, 2, 3, 4, 7]."""
    seeds: list[int] = []
    for part in filter(None, (p.strip() for p in text.split(","))):
        lo, sep, hi = part.partition("-")
        try:
            first, last = int(lo), int(hi) if sep else int(lo)
        except ValueError:
            raise click.BadParameter(f"{part!r} is not a seed or a range of seeds like 0-9", param_hint="--seeds") from None
        if first < 0 or last < first:
            raise click.BadParameter(f"{part!r}: seeds are whole numbers >= 0, ranges low-high", param_hint="--seeds")
        seeds += list(range(first, last + 1))
    if not seeds:
        raise click.BadParameter("no seeds given", param_hint="--seeds")
    return seeds


@click.command("study")
@click.argument("recordings", metavar="[RUN]...", nargs=-1, type=click.Path(exists=True, path_type=Path))
@click.option("--model", "model_path", required=True, type=click.Path(exists=True, dir_okay=False, path_type=Path),
              help="The trained model file (occlude train).")
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False, path_type=Path),
              help="Folder for study.json, the CSV tables and figures/.")
@click.option("--static", "statics", multiple=True, type=click.Path(exists=True, path_type=Path),
              help="A standing-still recording of the same scene, one per RUN in the same order.")
@click.option("--simulate", "recipe", type=click.Path(exists=True, dir_okay=False, path_type=Path), default=None,
              help="Simulate this run recipe instead of reading recordings: per seed the circling run and a "
              "standing-still control (as many frames as one full circle, from its start pose).")
@click.option("--seeds", default="0", show_default=True, help="Simulator seeds for --simulate: 0-9, 3,5,8.")
@click.option("--held-out", is_flag=True, help=f"Allow seeds >= {HELD_OUT_FROM} (kept for the final held-out evaluation).")
@click.option("--steps", type=click.IntRange(min=1), default=None, help="Frames of each simulated circling run (default: the recipe's).")
@click.option("--law", default="", help="Law settings for --simulate, e.g. k_v=0.25,d0_m=1.2 (AimingParams fields).")
@click.option("--what-if", "what_if_text", default=None,
              help="Compare law settings for --simulate, ';' between settings: 'k_v=0.25;k_w=2;d0_m=1.3,v_max_mps=0.3'. "
              "Reports which names every object soonest, by time and by distance.")
@click.option("--instances", type=click.Path(exists=True, dir_okay=False, path_type=Path), default=None,
              help="CSV instance_id,class_name of the recordings' objects (default: instances.csv beside them).")
@click.option("--truth-field", default="label", show_default=True, help="Per-point field holding the instance id (0 = none).")
@click.option("--rule", type=click.Choice(["log", "vote"]), default="log", show_default=True,
              help="Fusion rule: weighted sum of log-probabilities, or weighted majority vote.")
@segment_options
@click.option("--no-figures", is_flag=True, help="Skip the figures.")
@click.option("--json", "as_json", is_flag=True, help="Print the summary as JSON instead of the table.")
@click.option("--overwrite", is_flag=True, help="Write into a non-empty --out.")
def study(recordings: tuple[Path, ...], model_path: Path, out_dir: Path, statics: tuple[Path, ...], recipe: Path | None,
          seeds: str, held_out: bool, steps: int | None, law: str, what_if_text: str | None, instances: Path | None,
          truth_field: str, rule: str, segment_params: SegmentParams, no_figures: bool, as_json: bool,
          overwrite: bool) -> None:
    """Score recognition by a circling sensor against a standing one, with the robot's own
    perception: per object and frame (visible fraction, segmented alone / merged / split),
    single-view accuracy, fused accuracy after half and one full circle."""
    from occlusion_cli.cli.output import echo_json, format_table
    from occlusion_cli.errors import ConfigError
    from occlusion_cli.learn.modelfile import load_model
    from occlusion_cli.study.runner import StudySettings, study_recordings, study_simulated
    from occlusion_cli.track.recording import FusionSettings

    if (recipe is None) == (not recordings):
        raise click.UsageError("give labeled recordings (RUN...) or --simulate RECIPE, not both or neither")
    if statics and len(statics) != len(recordings):
        raise click.UsageError(f"--static was given {len(statics)} times for {len(recordings)} recordings: one per RUN")
    if recipe is None and (what_if_text or law):
        raise click.UsageError("--law and --what-if need --simulate")
    seed_list = parse_seeds(seeds)
    if recipe is not None and max(seed_list) >= HELD_OUT_FROM and not held_out:
        raise click.UsageError(f"seeds >= {HELD_OUT_FROM} are kept for the held-out evaluation; pass --held-out to use them")
    if out_dir.exists() and any(out_dir.iterdir()) and not overwrite:
        raise click.UsageError(f"{out_dir} is not empty; pass --overwrite to write into it")
    from occlusion_cli.study.whatif import parse_settings, what_if, what_if_rows

    try:
        law_setting = parse_settings(law)[0] if law else {}
        settings_list = parse_settings(what_if_text) if what_if_text else None
    except ConfigError as exc:
        raise click.BadParameter(str(exc), param_hint="--law/--what-if") from None
    settings = StudySettings(segment_params=segment_params, fusion=FusionSettings(rule=rule), truth_field=truth_field,
                             instances=instances, figures=not no_figures)
    model = load_model(model_path)

    def progress(message: str) -> None:
        log.info("%s", message)

    if settings_list is not None:
        assert recipe is not None
        summary = what_if(recipe, seed_list, model, out_dir, [{**law_setting, **s} for s in settings_list],
                          steps=steps, study_settings=settings, progress=progress)
        if as_json:
            echo_json(summary)
            return
        click.echo(format_table(*what_if_rows(summary)))
        click.echo(f"soonest to name every object: by time {summary['soonest_by_time']}, "
                   f"by distance {summary['soonest_by_distance']}")
        return
    if recipe is not None:
        summary = study_simulated(recipe, seed_list, model, out_dir, steps=steps, law=law_setting, settings=settings,
                                  progress=progress)
    else:
        summary = study_recordings(recordings, model, out_dir, statics=statics or None, settings=settings,
                                   progress=progress)
    if as_json:
        echo_json(summary)
        return
    click.echo(format_table(summary["table"]["columns"], summary["table"]["rows"]))
    if summary["figures"]:
        click.echo(f"figures: {', '.join(summary['figures'])}")
