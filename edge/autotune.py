"""``inhand-edge autotune IMAGE... --pins N``: search detection settings on a few rest frames.

The public TacTip code tunes its detector by a cross-entropy search against the known pin
count. Here the search is small and staged, since the settings are nearly independent and
each frame costs under a millisecond:

1. probe the frames with the given (or default) settings to learn the pins' size;
2. flattening (``open`` / ``blur`` / ``none`` and the kernel size, from the pin size) times
   the threshold (Otsu's, or fixed levels across the flattened range): the candidate whose
   blob count is right on the most frames wins; among fixed levels that all count right,
   the middle of that run, the one furthest from failing either way;
3. the smallest pin area, in the gap between the smallest pins and the largest specks (dust,
   rim crumbs) the frames show, then the largest area and the shape filters, scaled to the
   pin size; the first candidate keeps ties.

A candidate's score is the mean absolute count error over the frames plus the layout's
irregularity: the fraction of blobs whose nearest-neighbour distance is off the median by
more than 35 % (a spurious blob or a missed pin shows up there even when the count is
right). The result is written as a ``[detect]`` TOML section.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import math
import sys
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from inhand.common.errors import InhandError
from inhand.edge.detect import DetectParams, PinDetector
from inhand.edge.detect_config import load_detection_config, params_toml, read_image

log = logging.getLogger(__name__)

__all__ = ["TuneResult", "add_arguments", "autotune", "evaluate", "irregularity", "main"]


class TuneError(InhandError, ValueError):
    """Autotuning cannot start (no frames, no pin count) or found nothing that works."""


@dataclass(frozen=True)
class TuneResult:
    """The best settings found: ``params``; ``score`` (0 is perfect); blob ``counts`` per
    frame; ``irregular``: mean fraction of blobs with an odd nearest-neighbour distance;
    ``tried``: candidates evaluated."""

    params: DetectParams
    score: float
    counts: tuple[int, ...]
    irregular: float
    tried: int


def irregularity(centres: np.ndarray) -> float:
    """Fraction of points (M, 2) whose nearest-neighbour distance is more than 35 % off the
    median nearest-neighbour distance (0 for a regular layout; 1 for fewer than 3 points)."""
    pts = np.asarray(centres, np.float64).reshape(-1, 2)
    if len(pts) < 3:
        return 1.0
    d, _ = cKDTree(pts).query(pts, k=2)
    nn = d[:, 1]
    med = float(np.median(nn))
    if med <= 0:
        return 1.0
    return float(np.mean(np.abs(nn - med) > 0.35 * med))


def evaluate(params: DetectParams, images: Sequence[np.ndarray], pins: int) -> tuple[float, tuple[int, ...], float]:
    """(score, counts per frame, irregularity) of ``params`` on rest frames with ``pins`` pins."""
    # Every frame on its own: a fresh background each frame, the window found once.
    detector = PinDetector(dataclasses.replace(params, background_every=1))
    counts, irregular = [], []
    for image in images:
        det = detector.detect(image)
        counts.append(len(det))
        irregular.append(irregularity(det.centres))
    err = float(np.mean(np.abs(np.asarray(counts) - pins))) / max(pins, 1)
    irr = float(np.mean(irregular))
    return 10.0 * err + irr, tuple(counts), irr


def _odd(x: float) -> int:
    k = max(3, int(round(x)))
    return k if k % 2 else k + 1


def autotune(
    images: Sequence[np.ndarray], pins: int, base: DetectParams | None = None
) -> TuneResult:
    """Search :class:`DetectParams` for ``images`` (rest frames, grey or BGR) with ``pins`` pins."""
    if not images:
        raise TuneError("autotune needs at least one rest frame")
    if pins < 2:
        raise TuneError(f"the sensor's pin count must be at least 2, got {pins}")
    base = base or DetectParams()
    tried = 0

    def run(p: DetectParams) -> tuple[float, tuple[int, ...], float]:
        nonlocal tried
        tried += 1
        try:
            return evaluate(p, images, pins)
        except ValueError:  # e.g. a region of interest that holds no pixel
            return math.inf, (), 1.0

    # 1. the pins' size, from the blobs a permissive detector finds
    probe = dataclasses.replace(base, min_area=1, min_fill=0.0, min_inertia=0.0)
    areas = np.concatenate([PinDetector(probe).detect(im).areas for im in images[:3]])
    if areas.size == 0:
        raise TuneError("no bright blobs at all in the frames: is the camera seeing the pins?")
    # The pins are the most common size: the median of the largest `pins` blobs per frame.
    area = float(np.median(np.sort(areas)[-pins * min(3, len(images)):]))
    diameter = 2.0 * math.sqrt(area / math.pi)
    log.info("autotune: pins of about %.0f px² (%.1f px across)", area, diameter)
    sized = dataclasses.replace(
        base,
        min_area=max(1, int(0.25 * area)),
        max_area=max(int(4 * area), base.min_area + 1, 16),
    )

    # 2. flattening x threshold
    flattens = [("open", _odd(k * diameter)) for k in (2.0, 3.0, 4.5)]
    flattens += [("blur", _odd(k * diameter)) for k in (3.0, 5.0)] + [("none", sized.flatten_size)]
    best: tuple[float, DetectParams, tuple[int, ...], float] = (math.inf, sized, (), 1.0)
    for flatten, size in flattens:
        p = dataclasses.replace(sized, flatten=flatten, flatten_size=min(size, 255))  # type: ignore[arg-type]
        cands = [dataclasses.replace(p, threshold="otsu")]
        scored = [(run(c), c) for c in cands]
        levels = [float(v) for v in np.unique(np.geomspace(4, 200, 16).round())]
        fixed = [(run(dataclasses.replace(p, threshold="fixed", level=v)),
                  dataclasses.replace(p, threshold="fixed", level=v))
                 for v in levels]
        scored.append(_middle_of_best(fixed))
        for (score, counts, irr), cand in scored:
            if score < best[0] - 1e-9:
                best = (score, cand, counts, irr)
    if not math.isfinite(best[0]):
        raise TuneError("no setting could be evaluated on these frames")

    # 3. the smallest pin area from the gap between pins and specks, then the other limits
    p0 = best[1]
    min_area = _min_area(dataclasses.replace(p0, min_area=1, min_fill=0.0, min_inertia=0.0), images, pins)
    for lo, hi, fill, inertia in [
        (a, b, f, i)
        for a in dict.fromkeys([min_area] + [max(1, int(k * area)) for k in (0.25, 0.33, 0.4, 0.5)])
        for b in (2.5, 4.0, 6.0)
        for f in (0.5, 0.6, 0.7)
        for i in (0.2, 0.3, 0.45)
    ]:
        cand = dataclasses.replace(
            p0, min_area=lo, max_area=max(int(hi * area), lo + 1), min_fill=fill, min_inertia=inertia,
        )
        score, counts, irr = run(cand)
        if score < best[0] - 1e-9 or (best[1] is p0 and score <= best[0] + 1e-9):
            best = (score, cand, counts, irr)
    score, params, counts, irr = best
    final = dataclasses.replace(params, background_every=base.background_every)
    log.info("autotune: %d candidates; best score %.4f; %d of %d frames with %d blobs",
             tried, score, sum(c == pins for c in counts), len(counts), pins)
    return TuneResult(final, score, counts, irr, tried)


def _min_area(params: DetectParams, images: Sequence[np.ndarray], pins: int) -> int:
    """The area between the pins and the specks below them (dust, rim crumbs), px².

    Per frame, the ``pins`` largest blobs are pins; the smallest of them over all frames is
    the smallest pin, and the largest blob below it the largest speck. The limit is their
    geometric mean (0.65 of the smallest pin when no speck was seen).
    """
    detector = PinDetector(dataclasses.replace(params, background_every=1))
    smallest_pin, largest_speck = math.inf, 0.0
    for image in images:
        areas = np.sort(detector.detect(image).areas)[::-1]
        if len(areas) >= pins:
            smallest_pin = min(smallest_pin, float(areas[pins - 1]))
            if len(areas) > pins:
                largest_speck = max(largest_speck, float(areas[pins]))
    if not math.isfinite(smallest_pin):
        return params.min_area if params.min_area > 1 else 4
    if largest_speck <= 0 or largest_speck >= smallest_pin:
        return max(1, int(0.65 * smallest_pin))
    return max(1, int(math.ceil(math.sqrt(largest_speck * smallest_pin))))


def _middle_of_best(scored: list[tuple[tuple[float, tuple[int, ...], float], DetectParams]]):
    """Among fixed levels (ascending), the middle one of the longest run of the best score."""
    best = min(s[0][0] for s in scored)
    runs, current = [], []
    for item in scored:
        if item[0][0] <= best + 1e-9:
            current.append(item)
        elif current:
            runs.append(current)
            current = []
    if current:
        runs.append(current)
    longest = max(runs, key=len)
    return longest[len(longest) // 2]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("images", nargs="+", metavar="IMAGE", help="a few frames of the sensor at rest")
    parser.add_argument("--pins", type=int, required=True, metavar="N",
                        help="the sensor's pin count (127 or 331 on a TacTip, 26 on a TacThumb)")
    parser.add_argument("--config", metavar="FILE", default=None,
                        help="start from this config's [detect] (or the agent's config)")
    parser.add_argument("--out", metavar="FILE", default=None,
                        help="write the [detect] section here (default: print it)")


def main(args: argparse.Namespace) -> int:
    base = load_detection_config(args.config).detect
    images = [read_image(p) for p in args.images]
    result = autotune(images, args.pins, base)
    wrong = sum(c != args.pins for c in result.counts)
    found = ", ".join(f"{n} pins x{k}" for n, k in sorted(Counter(result.counts).items()))
    comment = (
        f"inhand-edge autotune --pins {args.pins} on {len(images)} frames: {found} "
        f"({wrong} frames off); irregular {result.irregular:.3f}; {result.tried} candidates"
    )
    text = params_toml("detect", result.params, comment)
    if args.out:
        Path(args.out).write_text(text, encoding="utf-8")
        print(f"{args.out}: {comment}")
    else:
        sys.stdout.write(text)
    if wrong:
        log.warning("no setting found gives %d pins on every frame (%d of %d frames are off)",
                    args.pins, wrong, len(images))
    return 0
