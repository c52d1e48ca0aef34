"""Tracking independent frames: the similarity that lays the reference on a frame, and the
matching that grows from sure matches, on seeded lattices moved as a tapped skin moves (slid,
turned, spread, bulged; pins missing, glare added), against their known identities; and on
the 331-pin TacTip's deepest real taps beside the tracker as it was."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import cv2
import numpy as np
import pytest
from scipy.spatial import cKDTree

from inhand.edge.detect import DetectParams, PinDetector
from inhand.edge.track import PinTracker, pitch_of, reference_from_frames
from inhand.edge.track_free import align_similarity, reference_from_taps, similarity, track_free


def hex_lattice(rings: int, pitch: float, centre: tuple[float, float] = (320.0, 240.0)) -> np.ndarray:
    pts = []
    for q in range(-rings, rings + 1):
        for r in range(max(-rings, -q - rings), min(rings, -q + rings) + 1):
            pts.append((centre[0] + pitch * (q + r / 2), centre[1] + pitch * r * math.sqrt(3) / 2))
    return np.array(pts)


def tapped(ref: np.ndarray, rng: np.random.Generator, pitch: float, *, shift: tuple[float, float], deg: float,
           scale: float, bulge: float) -> np.ndarray:
    """The lattice slid, turned and spread as a whole, then pushed out radially around a contact
    (a bump of ``bulge`` pitches), with 0.03 pitch of detection noise."""
    centre = ref.mean(axis=0)
    moved = similarity(ref, centre, math.radians(deg), scale, np.array(shift) * pitch)
    contact = centre + np.array([0.5, -0.3]) * pitch
    v = moved - contact
    r = np.linalg.norm(v, axis=1, keepdims=True)
    moved = moved + bulge * pitch * v / np.maximum(r, 1e-9) * np.exp(-0.5 * (r / (4 * pitch)) ** 2) * (r / (4 * pitch))
    return moved + rng.normal(0, 0.03 * pitch, moved.shape)


CASES = [  # (shift in pitches, turn in degrees, spread, bulge in pitches)
    ((0.0, 0.0), 0.0, 1.0, 0.0),
    ((0.6, -0.4), 3.0, 1.0, 0.3),
    ((-1.1, 0.5), -6.0, 1.05, 0.6),
    ((0.9, 0.9), 5.0, 1.09, 0.9),
]


@pytest.mark.parametrize(("shift", "deg", "scale", "bulge"), CASES)
def test_identities_are_recovered_on_a_tapped_lattice(shift: tuple[float, float], deg: float, scale: float,
                                                     bulge: float) -> None:
    rng = np.random.default_rng(int(100 * (shift[0] + deg + scale + bulge)) % 2**32)
    pitch = 20.0
    ref = hex_lattice(8, pitch)
    frame = tapped(ref, rng, pitch, shift=shift, deg=deg, scale=scale, bulge=bulge)
    keep = rng.random(len(ref)) > 0.02  # 2 % of the pins not detected
    glare = ref.mean(axis=0) + rng.uniform(-1, 1, (5, 2)) * 9.5 * pitch  # blobs that are no pin
    blobs = np.concatenate([frame[keep], glare])
    order = rng.permutation(len(blobs))
    blobs = blobs[order]
    truth = np.full(len(ref), -1)
    truth[np.flatnonzero(keep)] = np.argsort(order)[: keep.sum()]
    match, pins = track_free(ref, blobs, pitch)
    right = (match == truth) & (truth >= 0)
    wrong = (match >= 0) & (match != truth)
    assert right.sum() >= 0.99 * keep.sum() and wrong.sum() <= 1, (right.sum(), keep.sum(), wrong.sum())
    assert np.abs(pins[right] - frame[right]).max() < 0.2 * pitch
    if bulge or shift != (0.0, 0.0):  # the tracker from the reference alone gets these wrong
        r = PinTracker(ref).update(blobs)
        tracked_right = (r.detection == truth) & (truth >= 0)
        assert tracked_right.sum() < right.sum()


def test_the_alignment_finds_the_slide_turn_and_spread() -> None:
    rng = np.random.default_rng(4)
    pitch = 20.0
    ref = hex_lattice(8, pitch)
    for _ in range(8):
        shift = rng.uniform(-1, 1, 2)
        shift *= rng.uniform(0, 1.3) / np.linalg.norm(shift)  # up to 1.3 pitches (the real taps' p90: 1.26)
        deg, scale = float(rng.uniform(-7, 7)), float(rng.uniform(0.98, 1.1))
        frame = similarity(ref, ref.mean(axis=0), math.radians(deg), scale, shift * pitch)
        frame = frame + rng.normal(0, 0.03 * pitch, frame.shape)
        laid = align_similarity(ref, frame[rng.permutation(len(frame))], pitch)
        assert np.abs(laid - frame).max() < 0.15 * pitch, (shift, deg, scale)


def test_too_few_blobs_give_nothing_seen() -> None:
    ref = hex_lattice(3, 20.0)
    match, pins = track_free(ref, np.zeros((2, 2)), 20.0)
    assert (match == -1).all() and np.array_equal(pins, ref)


def test_the_deepest_real_taps_are_tracked_better_than_from_the_reference(franka_data: Path) -> None:
    split = franka_data / "train"
    with open(split / "targets.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    rows.sort(key=lambda r: float(r["pose_z"]))
    det = PinDetector(DetectParams(min_area_ratio=0.3))  # the rim's glare fragments are no pins

    def blobs(r: dict[str, str]) -> np.ndarray:
        return np.asarray(det.detect(cv2.imread(str(split / "images" / r["sensor_image"]), cv2.IMREAD_UNCHANGED))
                          .centres, np.float64)

    ref = reference_from_frames([blobs(r) for r in rows[:15]]).astype(np.float64)  # the shallowest taps
    deep = [blobs(r) for r in rows[-25:]]  # 5.8-6 mm
    pitch = pitch_of(ref)
    free = np.mean([(track_free(ref, c, pitch)[0] >= 0).mean() for c in deep])
    old = np.mean([PinTracker(ref).update(c).seen.mean() for c in deep])
    assert free > 0.85 and free > old + 0.05, (free, old)


def test_the_reference_from_slid_taps_holds_every_pin_and_no_glare() -> None:
    """Taps slid by up to a pitch, turned and spread, each missing a few pins and holding glare at
    random places: every pin of the lattice once, at its place up to the frames' median slide."""
    rng = np.random.default_rng(5)
    pitch = 20.0
    ref = hex_lattice(8, pitch)
    frames = []
    for _ in range(12):
        moved = tapped(ref, rng, pitch, shift=tuple(rng.uniform(-1.0, 1.0, 2)), deg=float(rng.uniform(-5, 5)),
                       scale=float(rng.uniform(0.98, 1.06)), bulge=float(rng.uniform(0.0, 0.5)))
        keep = rng.random(len(ref)) > 0.02
        glare = ref.mean(axis=0) + rng.uniform(-1, 1, (5, 2)) * 9.5 * pitch
        frames.append(rng.permutation(np.concatenate([moved[keep], glare])))
    found = reference_from_taps(frames)
    assert len(found) == len(ref)
    # one reference pin to each lattice site, once the median slide is taken out
    d, j = cKDTree(found).query(ref)
    assert len(set(j.tolist())) == len(ref)
