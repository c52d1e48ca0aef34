"""Pin tracking: one-to-one assignment, identities under deformation, unseen pins, the
reference from rest frames, and detection + tracking through a simulated training run."""

from __future__ import annotations

import itertools
import json
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial import cKDTree

from inhand.edge.detect import PinDetector
from inhand.edge.track import (
    PinTracker,
    ReferencePinsError,
    TrackParams,
    assign,
    canonical_order,
    load_reference,
    pitch_of,
    reference_from_frames,
)
from inhand.twin.render import TACTIP331_640, TACTIP_640, FrameRenderer
from tests.edge.test_detect import hex_pins, layout_for


def naive_assign(pred: np.ndarray, blobs: np.ndarray, gate: float) -> float:
    """The least cost of any one-to-one matching (unmatched pin: gate**2), by enumeration."""
    n, m = len(pred), len(blobs)
    best = n * gate * gate
    for k in range(1, min(n, m) + 1):
        for pins in itertools.combinations(range(n), k):
            for chosen in itertools.permutations(range(m), k):
                d2 = ((pred[list(pins)] - blobs[list(chosen)]) ** 2).sum(axis=1)
                if (d2 < gate * gate).all():
                    best = min(best, d2.sum() + (n - k) * gate * gate)
    return best


def cost_of(pred: np.ndarray, blobs: np.ndarray, match: np.ndarray, gate: float) -> float:
    ok = match >= 0
    return float(((pred[ok] - blobs[match[ok]]) ** 2).sum() + (~ok).sum() * gate * gate)


def test_assign_is_the_optimal_one_to_one_matching(rng: np.random.Generator) -> None:
    for _ in range(150):
        n, m = int(rng.integers(1, 6)), int(rng.integers(1, 6))
        pred = rng.uniform(0, 3, (n, 2))
        blobs = rng.uniform(0, 3, (m, 2))
        gate = float(rng.uniform(0.3, 1.5))
        match = assign(pred, blobs, gate, k=m)
        used = match[match >= 0]
        assert len(np.unique(used)) == len(used), "a blob went to two pins"
        ok = match >= 0
        assert (np.linalg.norm(pred[ok] - blobs[match[ok]], axis=1) < gate).all()
        assert cost_of(pred, blobs, match, gate) == pytest.approx(naive_assign(pred, blobs, gate), abs=1e-9)


def test_two_pins_never_share_a_blob() -> None:
    # Nearest neighbour would give the one blob to both pins.
    pred = np.array([[0.0, 0.0], [10.0, 0.0]])
    blobs = np.array([[5.5, 0.0]])
    match = assign(pred, blobs, gate=8.0)
    assert sorted(match.tolist()) == [-1, 0] and match[1] == 0


def contact(ref: np.ndarray, centre: np.ndarray, depth: float, width: float, shear: np.ndarray,
            pitch: float) -> np.ndarray:
    """Displacements (N, 2) px of a press (radial bulge) with drag (shear), in pitches; the
    outermost ring, clamped at the skin's rim, moves at most a third as much."""
    v = ref - centre
    r = np.linalg.norm(v, axis=1, keepdims=True) + 1e-9
    g = np.exp(-0.5 * (r / width) ** 2)
    rho = np.linalg.norm(ref - ref.mean(axis=0), axis=1, keepdims=True)
    g *= np.clip(1.0 - 0.67 * (rho / rho.max()) ** 4, 0.0, 1.0)
    return depth * pitch * g * (v / width) + shear * pitch * g


def taps(ref: np.ndarray, pitch: float, rng: np.random.Generator, n: int, max_step: float):
    """True pin positions of ``n`` taps, each pressed and released in steps of at most
    ``max_step`` pitches per frame (every pin), up to ~2.5 pitches from rest."""
    pos = ref.copy()
    span = ref.max(axis=0) - ref.min(axis=0)
    made = 0
    while made < n:
        centre = ref.mean(axis=0) + rng.uniform(-0.3, 0.3, 2) * span
        target = ref + contact(ref, centre, rng.uniform(0.2, 1.6), rng.uniform(1.5, 4.0) * pitch,
                               rng.normal(0, 1.0, 2), pitch)
        if cKDTree(target).query(target, k=2)[0][:, 1].min() < 0.5 * pitch:
            continue  # the skin would fold
        made += 1
        for goal in (target, ref):
            while True:
                d = goal - pos
                far = np.linalg.norm(d, axis=1).max() / pitch
                if far <= max_step:
                    pos = goal.copy()
                    yield pos.copy()
                    break
                pos = pos + d * (max_step * rng.uniform(0.6, 1.0) / far)
                yield pos.copy()


@pytest.mark.parametrize("rings", [6, 10])
def test_identities_survive_taps_with_half_pitch_steps(rings: int, rng: np.random.Generator) -> None:
    ref = hex_pins(rings, (320.0, 240.0), 190.0)
    tracker = PinTracker(ref)
    pitch = tracker.pitch
    last = ref.astype(np.float32)
    frames = deepest = 0.0
    for pos in taps(ref, pitch, rng, 40, max_step=0.5):
        truth = pos + rng.normal(0, 0.05, pos.shape)
        dropped = rng.random(len(ref)) < 0.03
        # Specks and glints between the pins (none on top of a pin, where it would be taken
        # for the pin if the pin's own blob were missing).
        spurious = rng.uniform(ref.min(axis=0), ref.max(axis=0), (6, 2))
        spurious = spurious[cKDTree(truth).query(spurious)[0] > 0.5 * pitch][:2]
        blobs = np.concatenate([truth[~dropped], spurious])
        blobs = blobs[rng.permutation(len(blobs))]
        res = tracker.update(blobs)
        ok = res.seen
        assert np.abs(res.pins[ok] - truth[ok]).max(initial=0.0) < 1e-3, "a pin took a wrong blob"
        used = res.detection[ok]
        assert len(np.unique(used)) == len(used)
        np.testing.assert_allclose(blobs[used], res.pins[ok], atol=1e-4)
        # Not found: where it was last seen.
        np.testing.assert_array_equal(res.pins[~ok], last[~ok])
        assert (dropped | ok).mean() > 0.99, "pins lost that were there"
        last = res.pins
        frames += 1
        deepest = max(deepest, np.linalg.norm(pos - ref, axis=1).max() / pitch)
    assert frames > 200 and deepest > 1.5


@pytest.mark.parametrize("rings", [6, 10])
def test_single_frame_deformed_by_half_a_pitch(rings: int, rng: np.random.Generator) -> None:
    ref = hex_pins(rings, (320.0, 240.0), 190.0)
    tracker = PinTracker(ref)
    pitch = tracker.pitch
    for _ in range(60):
        disp = contact(ref, ref.mean(axis=0) + rng.normal(0, 2 * pitch, 2), 1.0,
                       rng.uniform(2.0, 4.0) * pitch, rng.normal(0, 1.0, 2), pitch)
        disp *= 0.5 * pitch * rng.uniform(0.6, 1.0) / np.linalg.norm(disp, axis=1).max()
        truth = ref + disp
        tracker.reset()
        res = tracker.update(truth[rng.permutation(len(ref))])
        assert res.seen.all()
        np.testing.assert_allclose(res.pins, truth, atol=1e-4)


def test_uniform_shift_of_almost_half_a_pitch_along_a_row() -> None:
    # The hardest case for nearest neighbours: every blob nearly half-way between two pins.
    ref = hex_pins(6, (0.0, 0.0), 120.0)
    tracker = PinTracker(ref)
    row = ref[np.argsort(np.linalg.norm(ref - ref[0], axis=1))[1]] - ref[0]
    truth = ref + 0.45 * row
    res = tracker.update(truth[::-1])
    np.testing.assert_allclose(res.pins, truth, atol=1e-4)


def test_identities_heal_at_rest() -> None:
    ref = hex_pins(6, (0.0, 0.0), 120.0)
    tracker = PinTracker(ref)
    tracker.update(ref)
    tracker._pred[[10, 11]] = tracker._pred[[11, 10]]  # as if a hard tap had swapped them
    res = tracker.update(ref)
    np.testing.assert_allclose(res.pins, ref, atol=1e-6)


def test_reset_and_empty_frames() -> None:
    ref = hex_pins(3, (50.0, 50.0), 30.0)
    tracker = PinTracker(ref, TrackParams(gate_px=4.0))
    moved = ref + 2.0
    assert tracker.update(moved).seen.all()
    res = tracker.update(np.zeros((0, 2)))
    assert res.matched == 0 and not res.seen.any()
    np.testing.assert_allclose(res.pins, moved, atol=1e-5)
    tracker.reset()
    np.testing.assert_allclose(tracker.update(np.zeros((0, 2))).pins, ref, atol=1e-5)


def test_bad_references_are_refused(tmp_path: Path) -> None:
    with pytest.raises(ReferencePinsError, match="shape"):
        PinTracker(np.zeros((5, 3)))
    with pytest.raises(ReferencePinsError, match="NaN"):
        PinTracker(np.array([[0.0, 0.0], [np.nan, 1.0]]))
    with pytest.raises(ReferencePinsError, match="coincide"):
        pitch_of(np.zeros((4, 2)))
    bad = tmp_path / "ref.json"
    bad.write_text('{"pins": [[1, 2], [3]]}')
    with pytest.raises(ReferencePinsError, match=str(bad)):
        load_reference(bad)
    with pytest.raises(ReferencePinsError, match="not found"):
        load_reference(tmp_path / "missing.json")
    good = tmp_path / "good.json"
    good.write_text(json.dumps({"pins": [[1.5, 2.0], [3.0, 4.0]], "rig": "x"}))
    np.testing.assert_allclose(load_reference(good), [[1.5, 2.0], [3.0, 4.0]])


def test_reference_is_the_per_pin_median_of_rest_frames(rng: np.random.Generator) -> None:
    truth = hex_pins(6, (320.0, 240.0), 190.0)
    frames = []
    for k in range(15):
        pts = truth + rng.normal(0, 0.2, truth.shape)
        keep = rng.random(len(truth)) > 0.05
        extra = rng.uniform(100, 500, (1, 2)) if k % 4 == 0 else np.zeros((0, 2))  # a flicker
        frames.append(np.concatenate([pts[keep], extra])[rng.permutation(keep.sum() + len(extra))])
    ref = reference_from_frames(frames)
    assert ref.shape == truth.shape and ref.dtype == np.float32
    d, _ = cKDTree(truth).query(ref)
    assert d.max() < 0.2
    np.testing.assert_array_equal(canonical_order(ref), np.arange(len(ref)))  # rows, then x
    # The order is the layout's, whatever order the frames list their blobs in.
    again = reference_from_frames([f[::-1] for f in frames[::-1]])
    np.testing.assert_allclose(again, ref, atol=1e-5)
    with pytest.raises(ReferencePinsError):
        reference_from_frames([])


@pytest.mark.parametrize("params", [TACTIP_640, TACTIP331_640])
def test_detect_and_track_a_training_run_of_rendered_frames(params, rng: np.random.Generator) -> None:
    """A training run: 40 contact locations rolled across the sensor, a few frames at
    each, rendered and detected by the real pipeline; every pin keeps its identity."""
    n = 127 if params is TACTIP_640 else 331
    rest = layout_for(params, n)
    renderer = FrameRenderer(params, seed=4)
    detector = PinDetector()
    ref = reference_from_frames([detector.detect(renderer.render(rest).image) for _ in range(5)])
    order = cKDTree(rest).query(ref)[1]  # reference row -> layout pin
    tracker = PinTracker(ref)
    pitch = tracker.pitch
    span = rest[:, 0].max() - rest[:, 0].min()
    # The grasp (pressed in over 6 frames), then 40 locations rolled across, 3 frames each.
    steps = [(0.0, depth) for depth in np.linspace(0.2, 1.2, 6)] + [(k / 39, 1.2) for k in range(40)]
    for step, (where, depth) in enumerate(steps):
        centre = rest.mean(axis=0) + np.array([(where - 0.5) * 0.6 * span, 0.0])
        disp = contact(rest, centre, depth, 3.0 * pitch, np.array([0.3 * depth, 0.0]), pitch)
        for _ in range(3):
            frame = renderer.render(rest + disp)
            res = tracker.update(detector.detect(frame.image))
            truth = frame.truth[order]
            assert res.seen.mean() >= 0.995
            err = np.linalg.norm(res.pins[res.seen] - truth[res.seen], axis=1)
            assert err.max() < 0.5, f"step {step}: a pin was given another's blob"


def test_label_image_shortcut_matches_like_the_centres_alone(monkeypatch: pytest.MonkeyPatch) -> None:
    """The tracker reads a frame's matches off the detector's label image when each pin's
    prediction lies in its own blob; through taps (slow and half-pitch steps, rendered and
    detected) and frames with a blob removed, it decides exactly as from the centres alone."""
    params = TACTIP_640
    rest = layout_for(params, 127)
    renderer = FrameRenderer(params, seed=9)
    detector = PinDetector()
    ref = reference_from_frames([detector.detect(renderer.render(rest).image) for _ in range(3)])
    by_labels, by_centres = PinTracker(ref), PinTracker(ref)
    shortcut = {"tried": 0, "taken": 0}
    real = PinTracker._label_matches

    def counted(self, det, c, pred):  # type: ignore[no-untyped-def]
        out = real(self, det, c, pred)
        shortcut["tried"] += 1
        shortcut["taken"] += out is not None
        return out

    monkeypatch.setattr(PinTracker, "_label_matches", counted)
    rng = np.random.default_rng(3)
    frames = 0
    for max_step in (0.1, 0.45):
        for k, pos in enumerate(taps(rest, by_labels.pitch, rng, 2, max_step)):
            det = detector.detect(renderer.render(pos).image)
            if k % 7 == 3:
                # One blob gone (a pin hidden): the shortcut must not apply.
                keep = np.arange(len(det)) != 5
                det = type(det)(det.centres[keep], det.areas[keep], det.stats, det.labels,
                                np.where(det.blob_of_label == 5, -1, det.blob_of_label - (det.blob_of_label > 5)),
                                det.origin)
            a, b = by_labels.update(det), by_centres.update(det.centres)
            np.testing.assert_array_equal(a.detection, b.detection)
            np.testing.assert_array_equal(a.pins, b.pins)
            frames += 1
    assert shortcut["tried"] == frames
    # Slow steps keep every prediction inside its blob: most frames take the shortcut.
    assert 0.3 * frames < shortcut["taken"] < frames
