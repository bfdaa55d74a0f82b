"""Would a segment's height above the support help the classifier? A feasibility measurement.

The covariance descriptor is centred: it sees an object's shape and size, not where it stands.
In clutter a coffee can whose lower part is hidden is the size of a mug, yet its top stands
0.12-0.18 m above the floor and a mug's at most 0.11 m (docs/study.md, "Ten development
seeds"). This script measures two things (``occlude train --support-height`` is the setting
that uses the height):

1. **On training views** (``datasets/objects8_occluded_train15.toml`` seed 0 by default: the
   study's training set, whole and partly hidden views): group 10-fold cross-validation over
   the instances of an RBF SVM on the demo's descriptor (``occlude train``'s vectors, C = 10,
   scikit-learn's scale gamma), with the kernel multiplied by exp(-beta (h1 - h2)^2 / var(h)),
   h a view's top height above the floor (95th percentile of its points' heights, from the
   camera poses of ``views.csv``). beta = 0 is the descriptor alone.
2. **On the robot's own estimate** (frames of ``datasets/clutter_high.toml``): the same top
   height measured above the support plane that ``segment_cloud`` finds (no ground truth),
   against the true height of the same points (the camera pose, the floor at z = 0), per
   segment.

    python benchmarks/support_height.py [--train-recipe ...] [--run-seeds 0,1,2] [--steps 12]

Several minutes (the training views take about two). Numbers from part 1 are on training
views, so an upper bound for what a study would show: a classifier using the height needs a
held-out study of its own.
"""

from __future__ import annotations

import argparse
import collections
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from occlusion_cli.features.covariance import TOP_PERCENTILE  # noqa: E402  (the descriptor's top)


def training_views(recipe: Path, seed: int, work: Path, betas: list[float], folds: int) -> None:
    from sklearn.model_selection import GroupKFold
    from sklearn.svm import SVC

    from occlusion_cli.demo import DEMO_C, DEMO_FEATURES, DEMO_NORMALS
    from occlusion_cli.features.covariance import DescriptorConfig
    from occlusion_cli.features.normals import NormalParams
    from occlusion_cli.learn.dataset import load_segment_folders
    from occlusion_cli.sim.recipe import load_recipe, make_dataset

    started = time.perf_counter()
    out = work / "train"
    make_dataset(load_recipe(recipe), seed, out)
    config = DescriptorConfig(features=DEMO_FEATURES, normals=NormalParams(method=DEMO_NORMALS))
    moments = load_segment_folders(out, config.normals)  # the reader takes each view's floor from views.csv
    table = moments.describe(config)  # segment folders are strict: every segment described, in order
    top = moments.moments.top_heights  # what --support-height reads, in metres
    X, y, groups = table.vectors, np.asarray(table.classes), np.asarray(table.groups)
    print(f"\n1. Training views: {recipe.name} seed {seed}, {len(y)} views of {len(set(groups))} instances "
          f"({time.perf_counter() - started:.0f} s to simulate and describe)")
    print("top height above the floor per class, m (5th / 50th / 95th percentile of the views):")
    for c in sorted(set(y)):
        print(f"  {c:18s} {' / '.join(f'{v:.3f}' for v in np.percentile(top[y == c], [5, 50, 95]))}")
    sq = (X**2).sum(axis=1)
    d2 = np.maximum(sq[:, None] + sq[None, :] - 2.0 * X @ X.T, 0.0)
    gamma = 1.0 / (X.shape[1] * X.var())  # scikit-learn's "scale", as occlude train's --gamma-scale 1
    h2 = (top[:, None] - top[None, :]) ** 2
    print(f"\ngroup {folds}-fold CV over instances, C = {DEMO_C}, kernel exp(-gamma d^2 - beta dh^2 / var(h))")
    print(f"{'beta':>6}  {'accuracy':>8}  {'errors':>6}  per class (share right)  most frequent confusions")
    for beta in betas:
        kernel = np.exp(-gamma * d2 - (beta / top.var()) * h2)
        predicted = np.empty(len(y), dtype=object)
        for train, test in GroupKFold(folds).split(X, y, groups):
            svc = SVC(kernel="precomputed", C=DEMO_C).fit(kernel[np.ix_(train, train)], y[train])
            predicted[test] = svc.predict(kernel[np.ix_(test, train)])
        right = predicted == y
        per_class = ", ".join(f"{c} {np.mean(right[y == c]):.3f}" for c in sorted(set(y)))
        confusions = collections.Counter(f"{a}->{b}" for a, b in zip(y[~right], predicted[~right], strict=True))
        top3 = ", ".join(f"{k} {n}" for k, n in confusions.most_common(3))
        print(f"{beta:6g}  {np.mean(right):8.4f}  {int((~right).sum()):6d}  {per_class}  {top3}")


def robot_estimate(recipe: Path, seeds: list[int], steps: int, work: Path) -> None:
    from occlusion_cli.features.covariance import segment_moments
    from occlusion_cli.io.frames import open_frames
    from occlusion_cli.motion.frames import transform_points
    from occlusion_cli.segment import SegmentParams, segment_cloud
    from occlusion_cli.sim.recipe import load_recipe, make_dataset

    errors, no_plane, segments = [], 0, 0
    for seed in seeds:
        out = work / f"run_{seed}"
        make_dataset(load_recipe(recipe), seed, out, steps=steps)
        with open_frames(out) as source:
            for cloud in source:
                seg = segment_cloud(cloud, SegmentParams())
                if seg.plane_coefficients is None:
                    no_plane += 1
                    continue
                # the heights classify_frame's descriptor reads, above the plane it found
                found = segment_moments(cloud, seg.labels, None, support_plane=seg.plane_coefficients)
                labels = np.asarray(seg.labels)
                world_z = transform_points(cloud.world_pose, cloud.points.astype(np.float64))[:, 2]
                for k, estimate in zip(found.ids, found.top_heights, strict=True):
                    at = (labels == k) & np.isfinite(world_z)
                    errors.append(estimate - np.percentile(world_z[at], TOP_PERCENTILE))  # the truth
                    segments += 1
    e = np.abs(np.asarray(errors))
    print(f"\n2. The robot's own estimate: {recipe.name} seeds {','.join(map(str, seeds))}, {steps} frames each, "
          f"{segments} segments (frames without a support plane: {no_plane})")
    print("top height above the plane segment_cloud found, minus the same points' true height (m):")
    print(f"  |error| median {np.median(e):.4f}, 90th percentile {np.percentile(e, 90):.4f}, "
          f"max {e.max():.4f}; signed median {np.median(errors):+.4f}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--train-recipe", type=Path, default=ROOT / "datasets" / "objects8_occluded_train15.toml")
    parser.add_argument("--train-seed", type=int, default=0)
    parser.add_argument("--betas", default="0,0.25,1,4", help="weights of the height term (0: descriptor alone)")
    parser.add_argument("--folds", type=int, default=10)
    parser.add_argument("--run-recipe", type=Path, default=ROOT / "datasets" / "clutter_high.toml")
    parser.add_argument("--run-seeds", default="0,1,2", help="development seeds (below 1000)")
    parser.add_argument("--steps", type=int, default=12)
    args = parser.parse_args(argv)
    seeds = [int(s) for s in args.run_seeds.split(",") if s]
    if any(s >= 1000 for s in seeds):
        parser.error("seeds from 1000 on are kept for held-out evaluations")
    with tempfile.TemporaryDirectory() as tmp:
        training_views(args.train_recipe, args.train_seed, Path(tmp), [float(b) for b in args.betas.split(",")],
                       args.folds)
        robot_estimate(args.run_recipe, seeds, args.steps, Path(tmp))
    return 0


if __name__ == "__main__":
    sys.exit(main())
