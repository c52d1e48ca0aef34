"""Benchmark of the perception models on GR2-sized data (2 sensors x 331 pins, 40 classes).

Figures (wall clock, ``time.perf_counter``, this machine, other work may share the cores):
model build time; the time of one decision (K = 10 frames, all 1,324 features, 40 classes)
with the histogram model (counts gathered, logs of products: hub/perception/histogram.py)
and, in the same run on the same frames, with the previous implementation (a gather from the
float64 log table and a sum) and with a straightforward loop over classes (the baselines;
timed in alternating blocks so that a change of load hits all three alike), and with the
improved method; Monte Carlo throughput (decisions per second, 1,000 per class). Synthetic
deflections stand in for twin data: the timing does not depend on what the pins say. The last
line printed is one JSON object with every figure.

``--accuracy`` adds the side-by-side errors of every registered method on the 1,000 real
TacTip frames (``--real``, seeded random 800 / 200 split; pose_6 in degrees and pose_2 in mm,
each binned into 40 classes; single-frame decisions), printed as markdown tables.

    .venv/bin/python -m bench.perception [--repeats N] [--accuracy [--real DIR]]
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from inhand.experiments.ablations import ABLATIONS  # noqa: F401 - registers the ablation variants
from inhand.hub.perception.features import FeatureSet
from inhand.hub.perception.histogram import HistogramModel, bin_index
from inhand.hub.perception.improved import METHODS, make_method
from inhand.hub.perception.validate import markdown_summary, monte_carlo, random_split

REAL = Path(__file__).resolve().parents[2] / "shared" / "data" / "tactip-127-surface2d"

SENSORS, PINS, CLASSES, FRAMES, K = 2, 331, 40, 10, 10


def synthetic(n_sets: int, seed: int) -> FeatureSet:
    """GR2-like sets: each class a smooth deflection pattern, move shear, frame noise (px)."""
    f = 2 * SENSORS * PINS
    phase = np.random.default_rng(0).uniform(0, 2 * np.pi, f)  # the sensor: same for every set
    rng = np.random.default_rng(seed)
    cv = np.linspace(-34.4, 32.3, CLASSES)
    y = np.tile(np.repeat(np.arange(CLASSES), FRAMES), n_sets)
    moves = np.arange(y.size) // FRAMES
    pattern = 2.0 * np.sin(cv[:, None] / 15.0 + phase[None, :])
    shear = rng.normal(0, 0.1, size=(moves.max() + 1, 1))
    X = pattern[y] + shear[moves] + rng.normal(0, 0.2, size=(y.size, f))
    return FeatureSet(X, y, cv[y], moves, moves // CLASSES, cv, "deg")


def previous_vectorised(model: HistogramModel, X: np.ndarray) -> np.ndarray:
    """The previous implementation: one gather of K*F rows of C values from the float64 log
    table (F * bins, C) and a sum over them."""
    rows = np.arange(model.n_features) * model.bins + bin_index(X, model.lo, model.hi, model.bins)
    return np.take(model.log_table.reshape(-1, model.n_classes), rows.ravel(), axis=0).sum(axis=0)


def per_class_loop(model: HistogramModel, X: np.ndarray) -> np.ndarray:
    """The straightforward implementation: one class at a time over its (F, bins) log table."""
    idx = bin_index(X, model.lo, model.hi, model.bins)
    cols = np.arange(model.n_features)[None, :]
    ll = np.empty(model.n_classes)
    for c in range(model.n_classes):
        table = model.log_table[:, :, c]
        ll[c] = table[cols, idx].sum()
    return ll


def timed(fn, repeats: int) -> float:
    """Median wall time of ``fn()`` in seconds."""
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def timed_alternating(fns: list[Callable[[], object]], repeats: list[int], blocks: int = 10) -> list[float]:
    """Median wall time in seconds of each of ``fns`` called ``repeats`` times, in ``blocks``
    rounds that time each function in turn (a few calls in a row, so its own data is as warm in
    the caches as when it runs alone)."""
    times: list[list[float]] = [[] for _ in fns]
    for _ in range(blocks):
        for fn, n, out in zip(fns, repeats, times, strict=True):
            for _ in range(max(n // blocks, 1)):
                t0 = time.perf_counter()
                fn()
                out.append(time.perf_counter() - t0)
    return [float(np.median(t)) for t in times]


def real_data_accuracy(folder: Path, iterations: int) -> dict[str, dict[str, float]]:
    """Mean errors of every method on the real frames, both labels; prints markdown tables."""
    from inhand.hub.import_images import import_images, relabel

    t0 = time.perf_counter()
    pose6 = import_images(folder / "frames_bw", folder / "targets.csv", "pose_6", "deg", n_classes=40)
    print(f"imported {pose6.n_frames} real frames in {time.perf_counter() - t0:.1f} s "
          f"({100 * pose6.seen.mean():.2f}% pins seen)")
    out: dict[str, dict[str, float]] = {}
    for ds in (pose6, relabel(pose6, "pose_2", "mm", 40)):
        train, test = random_split(ds.feature_set(), 800, seed=0)
        results = []
        for name in METHODS:
            m = make_method(name).fit(train.X, train.classes, train.n_classes, class_values=train.class_values,
                                      groups=train.groups, moves=train.moves)
            results.append(monte_carlo(m, test, iterations=iterations, frames=1, seed=1))
        print(f"\nreal data, {ds.label_name} ({ds.units}), 40 classes of "
              f"{np.diff(ds.class_values).mean():.3f} {ds.units}, 800 train / 200 test frames:\n")
        print(markdown_summary(results))
        out[ds.label_name] = {r.method: round(r.mean_error, 4) for r in results}
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=200, help="decisions timed (median reported)")
    ap.add_argument("--iterations", type=int, default=1000, help="Monte Carlo decisions per class")
    ap.add_argument("--accuracy", action="store_true", help="also compare all methods on the real frames")
    ap.add_argument("--real", type=Path, default=REAL, help="folder of the real TacTip frames")
    args = ap.parse_args()

    train, test = synthetic(10, 1), synthetic(5, 2)
    t0 = time.perf_counter()
    model = HistogramModel.fit(train.X, train.classes, CLASSES, class_values=train.class_values)
    build_s = time.perf_counter() - t0
    print(f"training: {train.X.shape[0]} frames x {train.X.shape[1]} features, {CLASSES} classes")
    print(f"histogram model build: {build_s * 1e3:.1f} ms")

    frames = test.X[test.classes == 17][:K]
    fast = model.log_likelihood(frames)
    for name, other in (("previous", previous_vectorised(model, frames)), ("per-class", per_class_loop(model, frames))):
        if not (np.allclose(fast, other, rtol=1e-12, atol=0.0) and np.argmax(fast) == np.argmax(other)):
            raise SystemExit(f"vectorised and {name} log likelihoods differ")
    vec_s, prev_s, loop_s = timed_alternating(
        [lambda: model.decide(frames), lambda: int(np.argmax(previous_vectorised(model, frames))),
         lambda: int(np.argmax(per_class_loop(model, frames)))],
        [args.repeats, args.repeats, max(args.repeats // 4, 10)])
    print(f"one decision, K={K}: vectorised {vec_s * 1e3:.3f} ms; previous (log-table gather) "
          f"{prev_s * 1e3:.3f} ms ({prev_s / vec_s:.1f}x); per-class loop {loop_s * 1e3:.3f} ms "
          f"({loop_s / vec_s:.1f}x)")

    t0 = time.perf_counter()
    improved = make_method("improved").fit(train.X, train.classes, CLASSES, class_values=train.class_values,
                                           groups=train.groups, moves=train.moves)
    improved_build_s = time.perf_counter() - t0
    imp_s = timed(lambda: improved.decide(frames), args.repeats)
    print(f"improved method build {improved_build_s:.2f} s, one decision {imp_s * 1e3:.3f} ms")

    paper = make_method("paper").fit(train.X, train.classes, CLASSES, class_values=train.class_values)
    paper_s = timed(lambda: paper.decide(frames), args.repeats)
    print(f"paper method (frame by frame, as the manipulation loop calls it), one decision {paper_s * 1e3:.3f} ms")
    t0 = time.perf_counter()
    res = monte_carlo(paper, test, iterations=args.iterations, frames=K)
    mc_s = time.perf_counter() - t0
    n_dec = args.iterations * CLASSES
    print(f"Monte Carlo (paper): {n_dec} decisions of {K} frames in {mc_s:.2f} s = {n_dec / mc_s:.0f}/s "
          f"(includes the likelihood of all {test.X.shape[0]} test frames); mean error {res.mean_error:.3f} deg")
    t0 = time.perf_counter()
    res_i = monte_carlo(improved, test, iterations=args.iterations, frames=K)
    mc_i_s = time.perf_counter() - t0
    print(f"Monte Carlo (improved): {n_dec / mc_i_s:.0f}/s; mean error {res_i.mean_error:.3f} deg")

    accuracy = real_data_accuracy(args.real, args.iterations) if args.accuracy else None

    print(json.dumps({
        "clock": "time.perf_counter wall",
        "features": int(train.X.shape[1]), "classes": CLASSES, "frames_per_decision": K,
        "train_frames": int(train.X.shape[0]),
        "histogram_build_ms": round(build_s * 1e3, 2),
        "decision_vectorised_ms": round(vec_s * 1e3, 4),
        "decision_previous_ms": round(prev_s * 1e3, 4),
        "speedup_vs_previous": round(prev_s / vec_s, 2),
        "decision_per_class_loop_ms": round(loop_s * 1e3, 4),
        "speedup_vs_loop": round(loop_s / vec_s, 2),
        "decision_goal_ms": 0.5,
        "decision_paper_method_ms": round(paper_s * 1e3, 4),
        "improved_build_s": round(improved_build_s, 3),
        "decision_improved_ms": round(imp_s * 1e3, 4),
        "monte_carlo_decisions_per_s_paper": round(n_dec / mc_s),
        "monte_carlo_decisions_per_s_improved": round(n_dec / mc_i_s),
        **({"real_data_mean_error": accuracy} if accuracy else {}),
    }))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
