"""Boxes against cylinders on the real mOSD learn scenes: every descriptor setting under both
protocols, with intervals and calibration (docs/classification.md's tables).

The 76 objects of the box scenes (learn 0-16) and the cylindric-object scenes (learn 33-44) of
../shared/data/mosd are cut by their ground-truth labels, named by physical object
(datasets/mosd_learn_objects.toml: 11 objects, checked by occlusion_cli.learn.lookalike), and
scored

- leaving one physical object out (``object``: what to expect on objects never seen), and
- leaving one scene out (``group``: the same objects recur across scenes, so this measures
  recognition of objects already seen),

C and gamma (and the block weight of a descriptor of several blocks) chosen by a grid search
inside every training part, grouped the same way (leave one object out inside; 5 grouped
folds inside leave-one-scene-out, to keep the run short), by the one-standard-error rule as
``occlude train`` chooses (``--selection best``: the plain argmax). Each row: accuracy with its Wilson
95 % interval (segments) and bootstrap interval (units), balanced accuracy (bootstrap), the
held-out probabilities' Brier score and ECE. An accuracy table, not a timing one; it is run by
hand and quoted (each normal method is estimated once per scene and cached, so reruns are
quick; the whole default run takes tens of minutes on two busy cores).

    python benchmarks/mosd_classification.py [--data ../shared/data] [--normals radius,grid,grid-segment]
        [--settings all|core] [--protocols object,group] [--riemann] [--augment] [--sim] [--json out.json]

``--riemann`` adds the affine-invariant kernel and the tangent space at the Riemannian mean;
``--augment`` trains with partial-view copies of the training objects; ``--sim`` trains on
simulated tabletop views (datasets/boxcyl_tabletop_train.toml, seed 0) alone and beside the
real objects. ``--scenes paper`` is the first version's 7-scene subset (leave-one-scene-out).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

from occlusion_cli.cli.output import format_table  # noqa: E402
from occlusion_cli.features.covariance import DescriptorConfig  # noqa: E402
from occlusion_cli.features.normals import NormalParams  # noqa: E402
from occlusion_cli.learn.cache import DescriptorCache, default_cache_dir  # noqa: E402
from occlusion_cli.learn.calibration import accuracy_intervals  # noqa: E402
from occlusion_cli.learn.dataset import DescriptorTable, load_moments  # noqa: E402
from occlusion_cli.learn.evaluate import cross_validate, evaluate_model, evaluation_units  # noqa: E402
from occlusion_cli.learn.lookalike import manifest_from_objects  # noqa: E402

OBJECTS = HERE.parent / "datasets" / "mosd_learn_objects.toml"
SIM_RECIPE = HERE.parent / "datasets" / "boxcyl_tabletop_train.toml"
SIM_CLASSES = {"cereal_box": "box", "coffee_can": "cylinder", "paper_towel_roll": "cylinder", "bottle": "cylinder"}
PAPER_SCENES = ["learn0", "learn5", "learn10", "learn33", "learn38", "learn40", "learn44"]
DEFAULT = "normals+xyz,normals"

# (label, DescriptorConfig keyword arguments); "core" runs the first six
SETTINGS: list[tuple[str, dict[str, Any]]] = [
    ("paper: 9 features, raw, additive floor", {"features": "xyz,rgb,normals", "regulariser": "additive"}),
    ("xyz,normals raw", {"features": "xyz,normals"}),
    ("xyz,normals core", {"features": "xyz,normals", "normalisation": "core"}),
    ("normals", {"features": "normals"}),
    (f"{DEFAULT} (default)", {"features": DEFAULT}),
    ("9 features raw", {"features": "xyz,rgb,normals"}),
    ("9 features core", {"features": "xyz,rgb,normals", "normalisation": "core"}),
    ("xyz", {"features": "xyz"}),
    ("normals+xyz,rgb,normals", {"features": "normals+xyz,rgb,normals"}),
]
CORE_SETTINGS = 5


def normal_setting(method: str, radius_m: float = 0.03, k: int = 30) -> NormalParams:
    """The normal setting compared under one method name (``grid-radius/4``: that method with
    ``sample_half_px`` 4; ``grid-radius/8/2``: and ``centre_step_px`` 2, blocks shared at every
    depth; ``grid-radius/8/2/0.003``: shared only where a block spans at most 3 mm)."""
    name, _, rest = method.partition("/")
    sample, _, rest = rest.partition("/")
    step, _, within = rest.partition("/")
    extra: dict[str, Any] = {"sample_half_px": int(sample)} if sample else {}
    if step:
        extra["centre_step_px"] = int(step)
        extra["share_within_m"] = float(within) if within else None
    return NormalParams(method=name, radius_m=radius_m, k=k, **extra)


def normals_label(normals: NormalParams) -> str:
    if normals.method == "hybrid":
        return f"hybrid k={normals.k} {normals.radius_m} m"
    if normals.method.startswith("grid-radius"):
        step = f"/{normals.centre_step_px}" if normals.centre_step_px > 1 else ""
        if normals.centre_step_px > 1 and normals.share_within_m is not None:
            step += f"/{normals.share_within_m:g}"
        return f"{normals.method}/{normals.sample_half_px}{step} {normals.radius_m} m"
    return f"{normals.method} {normals.radius_m} m"


def interval(values: list[float]) -> str:
    return f"{values[0]:.3f}-{values[1]:.3f}" if values else "-"


def row_of(normals: str, setting: str, protocol: str, report: dict[str, Any], seconds: float) -> dict[str, Any]:
    iv = report["intervals"]
    cal = report.get("calibration", {})
    return {
        "normals": normals, "descriptor": setting, "protocol": protocol, "n": iv["n_segments"],
        "units": iv["n_units"], "accuracy": iv["accuracy"], "accuracy_wilson_95": iv["accuracy_wilson_95"],
        "accuracy_bootstrap_95": iv["accuracy_bootstrap_95"], "balanced_accuracy": iv["balanced_accuracy"],
        "balanced_bootstrap_95": iv["balanced_accuracy_bootstrap_95"],
        "errors": int(round((1 - iv["accuracy"]) * iv["n_segments"])),
        "brier": cal.get("brier"), "ece": cal.get("ece"), "seconds": round(seconds, 1),
        "params": [f.get("params") for f in report.get("folds", [])],
    }


HEADERS = ["normals", "descriptor", "protocol", "accuracy", "Wilson 95", "bootstrap 95", "errors", "balanced",
           "bal. bootstrap 95", "Brier", "ECE", "s"]


def printable(row: dict[str, Any]) -> list[Any]:
    def num(v: Any) -> Any:
        return "-" if v is None else round(float(v), 3)

    return [row["normals"], row["descriptor"], row["protocol"], num(row["accuracy"]),
            interval(row["accuracy_wilson_95"]), interval(row["accuracy_bootstrap_95"]), row["errors"],
            num(row["balanced_accuracy"]), interval(row["balanced_bootstrap_95"]), num(row["brier"]),
            num(row["ece"]), row["seconds"]]


SELECTION = "one-se"  # as occlude train; --selection best for the plain argmax


def evaluate(table: DescriptorTable, config: DescriptorConfig, protocol: str, **kwargs: Any) -> dict[str, Any]:
    return cross_validate(table, protocol, block_sizes=config.block_lengths,
                          inner_folds=None if protocol == "object" else 5, selection=SELECTION, **kwargs)


# -- Riemannian treatments: nested selection over C and gamma, with the same splits -----------
def riemann_report(table: DescriptorTable, config: DescriptorConfig, protocol: str, kind: str) -> dict[str, Any]:
    """Leave-one-unit-out accuracy of an SVM on the affine-invariant kernel (``kind="ai"``)
    or on tangent vectors at the training part's Riemannian mean (``kind="tangent"``)."""
    from sklearn.model_selection import GroupKFold, LeaveOneGroupOut
    from sklearn.svm import SVC

    from occlusion_cli.features.spd import (
        affine_invariant_distance,
        expm_sym,
        riemannian_mean,
        tangent_vectors,
        unvectorize,
    )
    from occlusion_cli.learn.estimator import grid_search

    if config.blocks is not None:
        raise ValueError("Riemannian treatments here take one block")
    covs = expm_sym(unvectorize(table.vectors))
    y = table.classes.astype(str)
    units = evaluation_units(table, protocol)
    predicted = np.empty(len(y), dtype=object)
    sq = affine_invariant_distance(covs, covs) ** 2 if kind == "ai" else None
    for train, test in LeaveOneGroupOut().split(covs, y, units):
        if kind == "tangent":
            mean = riemannian_mean(covs[train])
            model, _ = grid_search(tangent_vectors(covs[train], mean), y[train], units[train],
                                   cv="logo" if protocol == "object" else 5, probability=False,
                                   selection=SELECTION)
            predicted[test] = model.predict(tangent_vectors(covs[test], mean))
            continue
        assert sq is not None
        d_train = sq[np.ix_(train, train)]
        base = 1.0 / np.mean(d_train)
        inner = (LeaveOneGroupOut() if protocol == "object" else GroupKFold(5)).split(train, y[train], units[train])
        inner = list(inner)
        best = (-1.0, 1.0, base)
        for C in (0.1, 1.0, 10.0, 100.0, 1000.0):
            for factor in (1 / 16, 1 / 4, 1.0, 4.0, 16.0):
                gamma = base * factor
                right = 0
                for a, b in inner:
                    if len(set(y[train][a])) < 2:
                        continue
                    svc = SVC(kernel="precomputed", C=C).fit(np.exp(-gamma * d_train[np.ix_(a, a)]), y[train][a])
                    right += int((svc.predict(np.exp(-gamma * d_train[np.ix_(b, a)])) == y[train][b]).sum())
                if right > best[0]:
                    best = (right, C, gamma)
        _, C, gamma = best
        svc = SVC(kernel="precomputed", C=C).fit(np.exp(-gamma * d_train), y[train])
        predicted[test] = svc.predict(np.exp(-gamma * sq[np.ix_(test, train)]))
    return {"intervals": accuracy_intervals(y, predicted.astype(str), units), "folds": []}


# -- simulated views ----------------------------------------------------------------------------
def sim_views(folder: Path) -> Path:
    """datasets/boxcyl_tabletop_train.toml with seed 0, regrouped as box/ and cylinder/ folders."""
    from occlusion_cli.sim.recipe import load_recipe, make_dataset

    raw = folder / "raw"
    if not (raw / "dataset.json").is_file():
        make_dataset(load_recipe(SIM_RECIPE), 0, raw)
    grouped = folder / "grouped"
    for cls_dir in raw.iterdir():
        if cls_dir.is_dir() and cls_dir.name in SIM_CLASSES:
            target = grouped / SIM_CLASSES[cls_dir.name]
            target.mkdir(parents=True, exist_ok=True)
            for inst in cls_dir.iterdir():
                link = target / inst.name
                if not link.exists():
                    os.symlink(inst.resolve(), link)
    return grouped


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--data", type=Path, default=HERE.parent.parent / "shared" / "data")
    parser.add_argument("--scenes", choices=["all", "paper"], default="all")
    parser.add_argument("--normals", default="radius,grid,grid-segment",
                        help="comma-separated normal methods (radius, hybrid, knn, grid, grid-segment)")
    parser.add_argument("--settings", choices=["all", "core", "default"], default="all",
                        help="default: the default descriptor only; core: the first five settings; all: every "
                        "setting for the first normal method "
                        "and the core ones for the others")
    parser.add_argument("--protocols", default="object,group")
    parser.add_argument("--riemann", action="store_true")
    parser.add_argument("--augment", action="store_true")
    parser.add_argument("--sim", action="store_true")
    parser.add_argument("--cache-dir", type=Path, default=None, help="descriptor cache (default: occlude's)")
    parser.add_argument("--json", type=Path, default=None, help="also write every row as JSON here")
    parser.add_argument("--selection", choices=["one-se", "best"], default="one-se",
                        help="how the nested search picks its setting (occlude train: one-se)")
    args = parser.parse_args()
    global SELECTION
    SELECTION = args.selection
    scene_dir = args.data / "mosd"
    if not (scene_dir / "learn0.pcd").is_file():
        print(f"missing {scene_dir}/learn*.pcd", file=sys.stderr)
        return 1
    scenes = PAPER_SCENES if args.scenes == "paper" else None
    protocols = ["group"] if args.scenes == "paper" else args.protocols.split(",")
    cache = DescriptorCache(args.cache_dir or default_cache_dir())
    rows: list[dict[str, Any]] = []

    def emit(row: dict[str, Any]) -> None:
        rows.append(row)
        print(format_table(HEADERS, [printable(row)]), file=sys.stderr, flush=True)

    with tempfile.TemporaryDirectory() as tmp:
        manifest = Path(tmp) / "mosd.toml"
        manifest.write_text(manifest_from_objects(OBJECTS, scene_dir, scenes))
        sim_folder = sim_views(Path(tmp) / "sim") if args.sim else None
        for n_method, method in enumerate(args.normals.split(",")):
            normals = normal_setting(method)
            label = normals_label(normals)
            start = time.perf_counter()
            moments = load_moments(manifest, normals, cache)
            print(f"{label}: {len(moments)} objects described in {time.perf_counter() - start:.1f} s",
                  file=sys.stderr)
            chosen = (SETTINGS if args.settings == "all" and n_method == 0 else
                      [st for st in SETTINGS if st[1]["features"] == DEFAULT][:1] if args.settings == "default"
                      else SETTINGS[:CORE_SETTINGS])
            for name, kwargs in chosen:
                config = DescriptorConfig(normals=normals, **kwargs)
                table = moments.describe(config)
                for protocol in protocols:
                    start = time.perf_counter()
                    emit(row_of(label, name, protocol, evaluate(table, config, protocol), time.perf_counter() - start))
            if args.riemann and n_method == 0:
                for kind, features in [("ai", "xyz,normals"), ("ai", "normals"), ("tangent", "xyz,normals")]:
                    config = DescriptorConfig(normals=normals, features=features)
                    table = moments.describe(config)
                    for protocol in protocols:
                        start = time.perf_counter()
                        what = "affine-invariant kernel" if kind == "ai" else "tangent space at Riemannian mean"
                        emit(row_of(label, f"{features}, {what}", protocol,
                                    riemann_report(table, config, protocol, kind), time.perf_counter() - start))
            if args.augment and n_method == 0:
                from occlusion_cli.learn.augment import AugmentParams, augmented_table

                for features in ["normals", DEFAULT]:
                    config = DescriptorConfig(normals=normals, features=features)
                    table = moments.describe(config)
                    copies = augmented_table(manifest, config, AugmentParams(partial_views=4))
                    for protocol in protocols:
                        start = time.perf_counter()
                        emit(row_of(label, f"{features} + 4 partial views per object", protocol,
                                    evaluate(table, config, protocol, extra_training=copies),
                                    time.perf_counter() - start))
            if sim_folder is not None:
                from occlusion_cli.learn.dataset import load_moments as load_sim
                from occlusion_cli.learn.estimator import grid_search

                sim_moments = load_sim(sim_folder, normals, cache)
                for features in ["xyz,rgb,normals", "xyz,normals", "normals", DEFAULT]:
                    config = DescriptorConfig(normals=normals, features=features)
                    table = moments.describe(config)
                    sim = sim_moments.describe(config)
                    start = time.perf_counter()
                    model, _ = grid_search(sim.vectors, sim.classes, sim.groups, class_weight="balanced",
                                           block_sizes=config.block_lengths, selection=SELECTION)
                    report = evaluate_model(model, table)
                    report["intervals"] = accuracy_intervals(table.classes, model.predict(table.vectors),
                                                             table.physical)
                    emit(row_of(label, f"{features}, trained on simulated views only", "held-out (real)",
                                report, time.perf_counter() - start))
                    for protocol in protocols:
                        start = time.perf_counter()
                        emit(row_of(label, f"{features}, real + simulated views", protocol,
                                    evaluate(table, config, protocol, extra_training=sim, class_weight="balanced"),
                                    time.perf_counter() - start))
    print(f"mOSD boxes (learn 0-16) vs cylinders (learn 33-44), {rows[0]['n'] if rows else 0} objects; "
          "object = leave one physical object out, group = leave one scene out; nested selection")
    print(format_table(HEADERS, [printable(r) for r in rows]))
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
