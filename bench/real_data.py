"""Passive localisation on every real set and label here: the papers' method beside the improved
one, train/val/test as published, one frame per decision.

- ``tactip-331-franka`` (331 pins, published splits): ``train/`` imported with 40 classes,
  ``val/`` and ``test/`` into its classes (``--classes-from``); labels ``pose_z`` (mm),
  ``pose_Rx``, ``pose_Ry`` (deg), each its own import. Fit on train; the figures on val (where a
  method would be chosen and tuned) and on test (reported once).
- ``tactip-127-surface2d`` (127 pins, no published split): a seeded random 70 / 10 / 20 %
  train / val / test split of its 1,000 frames (never by position: the rows sweep the angle);
  labels ``pose_2`` (mm), ``pose_6`` (deg), 40 classes over the training range.

Imports use the default detection and tracking (``--tracking auto``, ``[detect] min_area_ratio``
0.25) unless ``--tracking`` (and, for the 331-pin set, ``--min-area-ratio``) say otherwise; each
split is imported once and relabelled per label. Figures:
the Monte Carlo mean error (``--iterations`` decisions per class, seed 1), the ratio improved /
papers', and the methods' calibration (ECE) beside the papers'. ``improved-knn`` is the improved
method voting with the nearest training frames (:mod:`inhand.hub.perception.neighbours`); its
settings were chosen on the 331-pin set's ``val/`` alone, so its ``test/`` figures are its first. Time:
import and fit per set (clock: ``time.perf_counter``, this process).

    .venv/bin/python -m bench.real_data [--iterations 300] [--tracking auto|chain|aligned] [--sets 127,331]
        [--min-area-ratio 0.3] [--variants lda+interp,gauss+interp]

Prints one table, then one JSON object on the last line. The data: ../shared/data (or
$INHAND_SHARED/data).
"""

from __future__ import annotations

import argparse
import json
import os
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from inhand.edge.detect import DetectParams
from inhand.hub.dataset import Dataset
from inhand.hub.import_images import bin_into, import_images, relabel
from inhand.hub.perception.features import FeatureSet
from inhand.hub.perception.improved import make_method
from inhand.hub.perception.validate import monte_carlo

REPO = Path(__file__).resolve().parents[1]
LABELS_331 = {"pose_z": "mm", "pose_Rx": "deg", "pose_Ry": "deg"}
LABELS_127 = {"pose_2": "mm", "pose_6": "deg"}
METHODS = ("paper", "improved", "improved-knn")
# Where pose_z's error lies: the 331-pin set's tap depth in bands, mm (printed per method).
DEPTH_BANDS = {"0.5-2 mm": (0.5, 2.0), "2-4 mm": (2.0, 4.0), "4-6 mm": (4.0, 6.1)}


def _data() -> Path:
    for base in ([Path(os.environ["INHAND_SHARED"])] if os.environ.get("INHAND_SHARED") else []) + [
            REPO.parent / "shared", Path("/work/shared")]:
        if (base / "data").is_dir():
            return base / "data"
    raise SystemExit("real data not found: set INHAND_SHARED to the folder holding data/")


def _subset(fs: FeatureSet, rows: np.ndarray) -> FeatureSet:
    return FeatureSet(X=fs.X[rows], classes=fs.classes[rows], labels=fs.labels[rows], moves=fs.moves[rows],
                      groups=fs.groups[rows], class_values=fs.class_values, units=fs.units,
                      directions=fs.directions[rows])


def _score(train: FeatureSet, tests: dict[str, FeatureSet], iterations: int, methods: tuple[str, ...] = METHODS,
           regions: dict[str, tuple[float, float]] | None = None) -> dict[str, dict[str, dict[str, float]]]:
    out: dict[str, dict[str, dict[str, float]]] = {}
    for name in methods:
        t0 = time.perf_counter()
        m = make_method(name).fit(train.X, train.classes, train.n_classes, class_values=train.class_values,
                                  groups=train.groups, moves=train.moves, directions=train.directions)
        fit_s = time.perf_counter() - t0
        out[name] = {}
        for split, test in tests.items():
            r = monte_carlo(m, test, iterations=iterations, frames=1, seed=1, regions=regions)
            out[name][split] = {"mean_error": r.mean_error, "ece": r.calibration.ece, "nll": r.calibration.nll,
                                "accuracy": r.calibration.accuracy, "fit_s": fit_s,
                                **{f"region {k}": v.error for k, v in r.regions.items()}}
    return out


def _into(ds: Dataset, train: Dataset, label: str, units: str) -> Dataset:
    """``ds`` labelled by its stored ``label`` in ``train``'s classes (as --classes-from does)."""
    assert ds.true_pose is not None
    labels = ds.true_pose[:, ds.true_pose_fields.index(label)]
    classes, clipped = bin_into(labels, train.class_values, clip=True)
    return replace(ds, labels=labels, classes=classes, class_values=train.class_values, units=units,
                   label_name=label, label_field=label, extra={**ds.extra, "clipped_labels": clipped})


def _franka(root: Path, iterations: int, tracking: str, detect: DetectParams,
            variants: tuple[str, ...] = ()) -> dict[str, object]:
    d = root / "tactip-331-franka"
    res: dict[str, object] = {}
    t0 = time.perf_counter()  # one import per split; the other labels are the same frames relabelled
    first, first_units = next(iter(LABELS_331.items()))
    train0 = import_images(d / "train" / "images", d / "train" / "targets.csv", first, first_units, n_classes=40,
                           tracking=tracking, detect_params=detect)  # type: ignore[arg-type]
    splits0 = {s: import_images(d / s / "images", d / s / "targets.csv", first, first_units, classes_from=train0,
                                clip_labels=True, tracking=tracking, detect_params=detect)  # type: ignore[arg-type]
               for s in ("val", "test")}
    import_s = time.perf_counter() - t0
    for label, units in LABELS_331.items():
        train = train0 if label == first else relabel(train0, label, units, 40)
        splits = {s: (ds if label == first else _into(ds, train, label, units)) for s, ds in splits0.items()}
        depth = label == "pose_z"
        scores = _score(train.feature_set(), {s: ds.feature_set() for s, ds in splits.items()}, iterations,
                        METHODS + (variants if depth else ()), DEPTH_BANDS if depth else None)
        res[label] = {"units": units, "pins": int(train.pin_counts[0]), "seen": float(train.seen.mean()),
                      "seen_by_split": {"train": float(train.seen.mean()),
                                        **{s: float(ds.seen.mean()) for s, ds in splits.items()}},
                      "pins_by_split": {"train": int(train.pin_counts[0]),
                                        **{s: int(ds.pin_counts[0]) for s, ds in splits.items()}},
                      "clipped": {s: int(ds.extra.get("clipped_labels", 0)) for s, ds in splits.items()},
                      "import_s": import_s, "scores": scores}
    return res


def _surface(root: Path, iterations: int, tracking: str, detect: DetectParams) -> dict[str, object]:
    d = root / "tactip-127-surface2d"
    res: dict[str, object] = {}
    t0 = time.perf_counter()
    base = import_images(d / "frames_bw", d / "targets.csv", "pose_6", "deg", n_classes=40,
                         tracking=tracking, detect_params=detect)  # type: ignore[arg-type]
    import_s = time.perf_counter() - t0
    order = np.random.default_rng(0).permutation(base.n_frames)
    n_tr, n_va = int(0.7 * base.n_frames), int(0.1 * base.n_frames)
    rows = {"train": np.sort(order[:n_tr]), "val": np.sort(order[n_tr:n_tr + n_va]),
            "test": np.sort(order[n_tr + n_va:])}
    for label, units in LABELS_127.items():
        ds = base if label == "pose_6" else relabel(base, label, units, 40)
        fs = ds.feature_set()
        # the classes over the training frames' range: relabel the whole set, then split
        scores = _score(_subset(fs, rows["train"]), {s: _subset(fs, rows[s]) for s in ("val", "test")}, iterations)
        res[label] = {"units": units, "pins": int(ds.pin_counts[0]), "seen": float(ds.seen.mean()),
                      "import_s": import_s, "scores": scores}
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--iterations", type=int, default=300)
    ap.add_argument("--tracking", choices=("auto", "chain", "aligned"), default="auto")
    ap.add_argument("--sets", default="127,331", help="which sets: 127, 331 or both (default)")
    ap.add_argument("--min-area-ratio", type=float, default=DetectParams().min_area_ratio,
                    help="[detect] min_area_ratio for the 331-pin set (its rim's glare fragments; default: the "
                         "detector's, 0.3; 0: off)")
    ap.add_argument("--variants", default="",
                    help="also these research variants on the 331-pin pose_z, with its error by depth band, e.g. "
                         "lda+interp,gauss+interp (inhand.experiments.ablations)")
    args = ap.parse_args()
    variants = tuple(v for v in args.variants.split(",") if v)
    if variants:
        import inhand.experiments.ablations  # noqa: F401  (registers the variants)
    root = _data()
    which = set(args.sets.split(","))
    sets: dict[str, dict[str, object]] = {}
    if "127" in which:
        sets["tactip-127-surface2d"] = _surface(root, args.iterations, args.tracking, DetectParams())
    if "331" in which:
        sets["tactip-331-franka"] = _franka(root, args.iterations, args.tracking,
                                            DetectParams(min_area_ratio=args.min_area_ratio), variants)
    print(f"{'set':22s} {'label':8s} {'split':5s} {'paper':>9s} {'improved':>9s} {'ratio':>6s} "
          f"{'imp-knn':>9s} {'ratio':>6s} {'ECE p/i/k':>17s} {'pins':>5s} {'seen':>6s}")
    ratios, knn_ratios = {}, {}
    for set_name, labels in sets.items():
        for label, r in labels.items():
            assert isinstance(r, dict)
            for split in ("val", "test"):
                p, i = r["scores"]["paper"][split], r["scores"]["improved"][split]
                k = r["scores"]["improved-knn"][split]
                ratio, kratio = i["mean_error"] / p["mean_error"], k["mean_error"] / p["mean_error"]
                ratios[f"{set_name}/{label}/{split}"] = round(ratio, 4)
                knn_ratios[f"{set_name}/{label}/{split}"] = round(kratio, 4)
                print(f"{set_name:22s} {label:8s} {split:5s} {p['mean_error']:7.3f}{r['units']:>2s} "
                      f"{i['mean_error']:7.3f}{r['units']:>2s} {ratio:6.2f} {k['mean_error']:7.3f}{r['units']:>2s} "
                      f"{kratio:6.2f} {p['ece']:5.3f}/{i['ece']:5.3f}/{k['ece']:5.3f} "
                      f"{r['pins']:5d} {100 * r['seen']:5.1f}%")
    franka = sets.get("tactip-331-franka", {}).get("pose_z")
    if isinstance(franka, dict):
        print(f"\ntactip-331-franka pose_z by depth band, val (mm): {'method':18s} {'all':>7s} "
              + " ".join(f"{b:>9s}" for b in DEPTH_BANDS))
        for name, per_split in franka["scores"].items():
            v = per_split["val"]
            print(f"{'':47s} {name:18s} {v['mean_error']:7.3f} "
                  + " ".join(f"{v['region ' + b]:9.3f}" for b in DEPTH_BANDS))
    test_ratios = {k: v for k, v in ratios.items() if k.endswith("/test")}
    knn_test = {k: v for k, v in knn_ratios.items() if k.endswith("/test")}
    summary = {
        "iterations": args.iterations, "tracking": args.tracking, "frames_per_decision": 1,
        "min_area_ratio_331": args.min_area_ratio,
        "sets": json.loads(json.dumps(sets, default=float)),
        "ratio_improved_to_paper": ratios,
        "ratio_improved_knn_to_paper": knn_ratios,
        "goal_0.6x_on_every_test_label": {"improved": all(v <= 0.6 for v in test_ratios.values()),
                                          "improved-knn": all(v <= 0.6 for v in knn_test.values())},
    }
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
