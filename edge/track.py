"""Pin tracking: give every detected blob the identity of one reference (rest) pin.

Identities are the rows of the reference pins (N, 2) px. Each frame, coarse to fine:

1. match the detections to where the pins were in the previous frame, one-to-one, within a
   gate of ``gate_pitch`` pitches: the assignment of least summed squared distance, a pin
   left unmatched costing the gate squared (so no chain of pins is shifted by one to fill a
   gap). The Hungarian method runs only on the few pins whose gate holds more than one blob
   or whose blob is wanted by more than one pin; every other match is already unique;
2. smooth the matched displacements over each pin's neighbourhood in the reference layout
   (a Gaussian of ``smooth_pitch`` pitches; matches that disagree with their neighbours by
   more than a quarter pitch are left out), move every pin's prediction by that field, and
   match again with a gate shrinking to ``fine_gate_pitch``: a pin is then identified by
   where its neighbours say it went, so a deformation of up to half a pitch between two
   frames does not swap pins;
3. a pin left without a blob keeps its last position and is flagged unseen; internally its
   prediction follows its neighbours so that it is found again when it reappears.

Most frames need none of that: when every pin's nearest blob is within 0.2 pitch of its
prediction and no other blob within 0.6 pitch, the nearest blob is the match and the frame
costs one nearest-neighbour query; given the detector's label image, when each pin's
predicted position lies inside its own blob (one blob per pin) whose centre is within 0.2
pitch, it costs one gather. And identities heal: a frame at rest that matches the
reference beyond doubt, while some tracked pin sits a pitch from its rest position (motion
beyond the gate earlier), re-anchors every pin to the reference.

Pixels as in :mod:`inhand.edge.detect`: x right, y down.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy import sparse
from scipy.optimize import linear_sum_assignment
from scipy.spatial import cKDTree

from inhand.common.config import setting
from inhand.common.errors import InhandError
from inhand.edge.detect import Detection

log = logging.getLogger(__name__)

__all__ = [
    "PinTracker", "ReferencePinsError", "TrackParams", "TrackResult", "assign", "canonical_order",
    "load_reference", "pitch_of", "reference_from_frames",
]

# Cost of a pair outside the gate: never chosen.
_FORBID = 1e12
# Sure matches (pitches): nearest blob within _SURE_NEAR, no other within _SURE_FAR.
_SURE_NEAR = 0.2
_SURE_FAR = 0.6
# A match whose displacement differs from its neighbours' fit by more than this (pitches) is
# left out of the field (a probable wrong match).
_OUTLIER = 0.25


class ReferencePinsError(InhandError, ValueError):
    """Reference (rest) pins are missing, malformed or cannot be computed from the frames."""


@dataclass(frozen=True)
class TrackParams:
    """Settings of :class:`PinTracker` (the ``[track]`` section of a config file).

    ``gate_px``: the largest move of a pin between two frames, px; 0 means ``gate_pitch``
    times the reference's pitch (median nearest-neighbour distance). ``passes``: matching
    passes; each after the first predicts every pin by its neighbours' smoothed displacement
    (Gaussian, ``smooth_pitch`` pitches) and shrinks the gate, down to ``fine_gate_pitch``
    pitches in the last pass.
    """

    gate_px: float = setting(0.0, lo=0.0, hi=10000.0)
    gate_pitch: float = setting(0.6, lo=0.05, hi=3.0)
    fine_gate_pitch: float = setting(0.35, lo=0.05, hi=3.0)
    passes: int = setting(2, lo=1, hi=6)
    smooth_pitch: float = setting(1.0, lo=0.1, hi=20.0)


@dataclass(frozen=True, eq=False)
class TrackResult:
    """Tracked pins of one frame.

    ``pins``: (N, 2) float32 px in reference order (unseen pins at their last position);
    ``seen``: (N,) bool; ``matched``: number of seen pins; ``detection``: (N,) int, the index
    of each pin's blob in the frame's centres, -1 when unseen.
    """

    pins: np.ndarray
    seen: np.ndarray
    matched: int
    detection: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))


def pitch_of(points: np.ndarray) -> float:
    """The pin pitch: median distance of each point (N, 2) px to its nearest neighbour, px."""
    pts = np.asarray(points, np.float64).reshape(-1, 2)
    if len(pts) < 2:
        raise ReferencePinsError(f"need at least 2 pins to know their pitch, got {len(pts)}")
    d, _ = cKDTree(pts).query(pts, k=2)
    pitch = float(np.median(d[:, 1]))
    if not pitch > 0:
        raise ReferencePinsError("reference pins coincide (pitch 0): is this a real reference?")
    return pitch


def assign(
    pred: np.ndarray, centres: np.ndarray, gate: float, tree: cKDTree | None = None, k: int = 4
) -> np.ndarray:
    """One-to-one match of predicted pins (N, 2) px to blobs (M, 2) px within ``gate`` px.

    Minimises the summed squared distances of the matched pairs plus ``gate**2`` for each pin
    left unmatched (a pair is only worth making when it is closer than the gate, and shifting
    a chain of pins by one to fill a gap costs more than it gains), over the ``k`` nearest
    blobs of each pin. Returns (N,) int: the blob of each pin, -1 for none; no blob goes to two pins.
    """
    n, m = len(pred), len(centres)
    out = np.full(n, -1, np.int64)
    if n == 0 or m == 0:
        return out
    tree = tree if tree is not None else cKDTree(centres)
    k = min(k, m)
    d, j = tree.query(pred, k=k, distance_upper_bound=gate)
    d, j = d.reshape(n, k), j.reshape(n, k)
    rows, cols = np.nonzero(j < m)
    pin, blob, dist = rows, j[rows, cols], d[rows, cols]
    deg_pin = np.bincount(pin, minlength=n)
    deg_blob = np.bincount(blob, minlength=m)
    unique = (deg_pin[pin] == 1) & (deg_blob[blob] == 1)
    out[pin[unique]] = blob[unique]
    if unique.all():
        return out
    # The rest are conflicts, solved exactly on the pins and blobs involved: one column per
    # blob, then one "unmatched" column per pin at the cost of the gate.
    cp, cb, cd = pin[~unique], blob[~unique], dist[~unique]
    pins_u, pi = np.unique(cp, return_inverse=True)
    blobs_u, bi = np.unique(cb, return_inverse=True)
    np_, nb = len(pins_u), len(blobs_u)
    cost = np.full((np_, nb + np_), _FORBID)
    cost[pi, bi] = cd * cd
    cost[np.arange(np_), nb + np.arange(np_)] = gate * gate
    r, c = linear_sum_assignment(cost)
    ok = c < nb
    out[pins_u[r[ok]]] = blobs_u[c[ok]]
    return out


class PinTracker:
    """Frame-to-frame tracking of the pins identified by ``reference`` (N, 2) px.

    ``update(centres (M, 2) px or Detection) -> TrackResult``; ``reset()`` returns every pin
    to its reference position (e.g. before matching a frame on its own).
    """

    def __init__(self, reference: np.ndarray, params: TrackParams | None = None) -> None:
        ref = np.asarray(reference, np.float64)
        if ref.ndim != 2 or ref.shape[1] != 2 or len(ref) < 2:
            raise ReferencePinsError(f"reference pins must have shape (N, 2) with N >= 2, got {ref.shape}")
        if not np.isfinite(ref).all():
            raise ReferencePinsError("reference pins hold NaN or infinite coordinates")
        self.params = p = params or TrackParams()
        self.reference = ref
        self.pitch = pitch_of(ref)
        coarse = p.gate_px or p.gate_pitch * self.pitch
        fine = min(coarse, p.fine_gate_pitch * self.pitch)
        self.gates = np.geomspace(coarse, fine, p.passes) if p.passes > 1 else np.array([coarse])
        # A pin is surely matched when its nearest blob is this close and the next one (or
        # any other pin's claim on it) this far, in px: then no pass can change the match.
        self._sure_near = min(_SURE_NEAR * self.pitch, coarse)
        self._sure_far = _SURE_FAR * self.pitch
        self._smoother = _Smoother(ref, p.smooth_pitch * self.pitch)
        self.reset()

    def reset(self) -> None:
        """Forget the motion so far: every pin back at its reference position."""
        self._pins = self.reference.astype(np.float32)
        self._pred = self.reference.copy()

    def update(self, centres: np.ndarray | Detection) -> TrackResult:
        """Identify this frame's blobs ``centres`` (M, 2) px; see the module docstring."""
        det = centres if isinstance(centres, Detection) else None
        c = det.centres if det is not None else centres
        c = np.asarray(c, np.float64).reshape(-1, 2)
        n = len(self.reference)
        if len(c) < 2:
            # Too few blobs to be a frame of this sensor (and to build a useful search tree).
            return TrackResult(self._pins.copy(), np.zeros(n, bool), 0, np.full(n, -1, np.int64))
        pred = self._pred
        tree: cKDTree | None = None
        match = self._label_matches(det, c, pred) if det is not None else None
        if match is None:
            tree = cKDTree(c)
            match = self._sure_matches(tree, pred, len(c))
        if match is None:
            assert tree is not None
            match = assign(pred, c, float(self.gates[0]), tree)
            for gate in self.gates[1:]:
                pred = pred + self._field(c, pred, match)
                match = assign(pred, c, float(gate), tree)
            seen = match >= 0
            if not seen.all():
                # Unseen pins drift with their neighbours in the prediction, not in the output.
                pred = pred + self._field(c, pred, match)
        seen = match >= 0
        found = c[match[seen]]
        if len(found):
            # Self-healing: a frame at rest in which some pin sits a pitch away from its
            # reference position means identities were lost earlier (motion beyond the
            # gate). If the frame matches the reference beyond doubt, take that.
            defl = ((found - self.reference[seen]) ** 2).sum(axis=1)
            pitch2 = self.pitch**2
            if defl.max() > 0.25 * pitch2 and np.count_nonzero(defl > 0.01 * pitch2) < 0.5 * len(defl):
                at_rest = self._sure_matches(tree if tree is not None else cKDTree(c), self.reference, len(c))
                if at_rest is not None:
                    log.info("pin identities re-anchored to the reference at rest")
                    match, pred = at_rest, self.reference
                    seen = match >= 0
                    found = c[match[seen]]
        self._pred = pred.copy()
        self._pred[seen] = found
        self._pins[seen] = found
        return TrackResult(self._pins.copy(), seen, len(found), match)

    def _label_matches(self, det: Detection, c: np.ndarray, pred: np.ndarray) -> np.ndarray | None:
        """The matches read off the detection's label image, when beyond doubt, else None.

        Beyond doubt: the frame holds exactly one blob per pin, each pin's predicted position
        lies inside a different blob (so every blob is claimed once), and each blob's centre
        is within ``_sure_near`` of the prediction. The blob is then the pin's by its pixels,
        not only by the nearness of its centre, and no search tree is needed: the common
        frame of a slow deformation costs one gather.
        """
        labels, lut = det.labels, det.blob_of_label
        if labels is None or lut is None or len(c) != len(pred):
            return None
        col = np.rint(pred[:, 0]).astype(np.intp) - det.origin[0]
        row = np.rint(pred[:, 1]).astype(np.intp) - det.origin[1]
        h, w = labels.shape
        if col.min() < 0 or row.min() < 0 or col.max() >= w or row.max() >= h:
            return None
        blob = lut[labels[row, col]].astype(np.int64)
        if blob.min() < 0 or np.bincount(blob, minlength=len(c)).max() > 1:
            return None
        if ((c[blob] - pred) ** 2).sum(axis=1).max() > self._sure_near**2:
            return None
        return blob

    def _sure_matches(self, tree: cKDTree, pred: np.ndarray, m: int) -> np.ndarray | None:
        """The matches when every pin's is beyond doubt (small motion), else None.

        Each pin's nearest blob within ``_sure_near``, no second blob within ``_sure_far``,
        no blob claimed twice; pins with no blob within the coarse gate are unseen.
        """
        d, j = tree.query(pred, k=2, distance_upper_bound=max(self._sure_far, float(self.gates[0])))
        near = d[:, 0] <= self._sure_near
        lost = d[:, 0] > self.gates[0]
        if not (near | lost).all() or (d[near, 1] < self._sure_far).any():
            return None
        match = np.where(near, j[:, 0], -1)
        if near.any() and np.bincount(match[near], minlength=m).max() > 1:
            return None
        return match

    def _field(self, c: np.ndarray, pred: np.ndarray, match: np.ndarray) -> np.ndarray:
        """(N, 2) px: how far each pin moved from ``pred``, from its matched neighbours.

        Robust to a few wrong matches: matches that disagree with the field of all by more
        than ``_OUTLIER`` pitches are left out of a second smoothing.
        """
        seen = match >= 0
        disp = c[np.maximum(match, 0)] - pred
        f = self._smoother.field(seen, disp)
        bad = seen & (((disp - f) ** 2).sum(axis=1) > (_OUTLIER * self.pitch) ** 2)
        if bad.any():
            f = self._smoother.field(seen & ~bad, disp)
        return f


class _Smoother:
    """A displacement field smoothed over each pin's neighbourhood in the reference layout.

    The field at pin i is the mean of the matched pins' displacements weighted by a Gaussian
    of width ``sigma`` px on their reference distance to i: one sparse product for all pins.
    (A locally affine fit follows strain better but, at the layout's edge, happily explains
    a row of pins shifted by one pitch as strain; the mean does not.)
    """

    def __init__(self, ref: np.ndarray, sigma: float) -> None:
        n = len(ref)
        pairs = cKDTree(ref).query_pairs(2.5 * sigma, output_type="ndarray").reshape(-1, 2)
        i = np.concatenate([pairs[:, 0], pairs[:, 1], np.arange(n)])
        j = np.concatenate([pairs[:, 1], pairs[:, 0], np.arange(n)])
        w = np.exp(-0.5 * ((ref[i] - ref[j]) ** 2).sum(axis=1) / sigma**2)
        self.weights = sparse.csr_matrix((w, (i, j)), shape=(n, n))

    def field(self, seen: np.ndarray, disp: np.ndarray) -> np.ndarray:
        """(N, 2) smoothed displacement, px, of ``disp`` (N, 2) px where ``seen`` (N,) bool
        (0 for a pin with no matched pin around it)."""
        cols = np.empty((len(seen), 3))
        cols[:, 0] = seen
        cols[:, 1:] = disp * cols[:, :1]
        m = self.weights @ cols
        w = m[:, :1]
        return np.divide(m[:, 1:], w, out=np.zeros_like(disp), where=w > 1e-9)


def canonical_order(points: np.ndarray, pitch: float | None = None) -> np.ndarray:
    """Indices that sort pins (N, 2) px row by row (top to bottom), left to right in a row.

    A row is a run of pins whose y values (sorted) are less than a quarter pitch apart.
    """
    pts = np.asarray(points, np.float64).reshape(-1, 2)
    if len(pts) < 2:
        return np.arange(len(pts))
    pitch = pitch or pitch_of(pts)
    by_y = np.argsort(pts[:, 1], kind="stable")
    row = np.concatenate([[0], np.cumsum(np.diff(pts[by_y, 1]) > 0.25 * pitch)])
    rows = np.empty(len(pts), np.int64)
    rows[by_y] = row
    return np.lexsort((pts[:, 0], rows))


class Candidates:
    """Blobs no seed pin took, grouped by where they stand (a pin the seed layout missed
    recurs at one place in many frames; a glint does not)."""

    def __init__(self, gate: float) -> None:
        self.gate = gate
        self.first = np.zeros((0, 2))  # where each group was first seen
        self.members: list[list[np.ndarray]] = []

    def add(self, blobs: np.ndarray, where: np.ndarray) -> None:
        """Blobs (K, 2) px of one frame, matched to the groups by ``where`` (K, 2): their
        positions, or those positions moved back onto the seed's layout."""
        if len(blobs) == 0:
            return
        match = assign(where, self.first, self.gate) if len(self.first) else np.full(len(blobs), -1)
        for blob, g in zip(blobs[match >= 0], match[match >= 0], strict=True):
            self.members[g].append(blob)
        self.first = np.concatenate([self.first, where[match < 0]])
        self.members.extend([b] for b in blobs[match < 0])

    def consensus(self, stack: np.ndarray, need: float) -> tuple[np.ndarray, int, int]:
        """Pins (P, 2) px: each seed pin's median over the frames ``stack`` (F, N, 2), NaN where
        unmatched, kept when matched in at least ``need`` frames, then each group of at least
        ``need`` blobs as its median; and how many seed pins were dropped, how many added."""
        keep = np.isfinite(stack[:, :, 0]).sum(axis=0) >= need
        pins = [np.nanmedian(stack[:, keep], axis=0).reshape(-1, 2)]
        added = [np.median(np.array(m), axis=0) for m in self.members if len(m) >= need]
        if added:
            pins.append(np.array(added))
        return np.concatenate(pins), int((~keep).sum()), len(added)


def reference_from_frames(
    frames: Sequence[Detection | np.ndarray], params: TrackParams | None = None,
    min_seen: float = 0.5,
) -> np.ndarray:
    """Reference (rest) pins (N, 2) float32 px: per-pin median over frames without contact.

    ``frames``: the detections (or blob centres (M, 2) px) of several rest frames. The frame
    with the median blob count is the seed layout and every frame is matched to it on its
    own (not tracked). A seed blob found in fewer than ``min_seen`` of the frames is dropped
    (a glint, dust, a flicker); blobs no seed pin took that recur at one place in at least
    ``min_seen`` of the frames are pins the seed frame missed, and are added. The result is
    in :func:`canonical_order`.
    """
    sets = [np.asarray(f.centres if isinstance(f, Detection) else f, np.float64).reshape(-1, 2) for f in frames]
    if not sets:
        raise ReferencePinsError("no frames given to compute the reference pins from")
    counts = np.array([len(s) for s in sets])
    if counts.max() < 2:
        raise ReferencePinsError(f"the frames hold at most {counts.max()} pins: is the camera seeing the sensor?")
    seed = sets[int(np.argsort(counts, kind="stable")[len(counts) // 2])]
    if len(seed) < 2:
        seed = sets[int(np.argmax(counts))]
    tracker = PinTracker(seed, params)
    gate = min(float(tracker.gates[-1]), 0.35 * tracker.pitch)
    stack = np.full((len(sets), len(seed), 2), np.nan)
    candidates = Candidates(gate)
    for k, s in enumerate(sets):
        tracker.reset()
        r = tracker.update(s)
        stack[k, r.seen] = s[r.detection[r.seen]]
        unused = np.ones(len(s), bool)
        unused[r.detection[r.seen]] = False
        candidates.add(s[unused], s[unused])
    ref, dropped, added = candidates.consensus(stack, min_seen * len(sets))
    if len(ref) < 2:
        raise ReferencePinsError("the rest frames do not agree on the pins (fewer than 2 pins seen in most frames)")
    if dropped or added:
        log.info("reference from %d frames: %d pins; dropped %d blobs seen in fewer than %.0f%% "
                 "of them, added %d the seed frame missed", len(sets), len(ref), dropped, 100 * min_seen, added)
    return ref[canonical_order(ref)].astype(np.float32)


def load_reference(path: str | Path) -> np.ndarray:
    """Reference pins (N, 2) float32 px from a JSON file ``{"pins": [[x, y], ...], ...}``
    (as ``inhand-edge calibrate`` writes; other keys are the caller's to check)."""
    path = Path(path)
    try:
        doc = json.loads(path.read_text())
    except FileNotFoundError:
        raise ReferencePinsError(f"{path}: reference pins file not found (run `inhand-edge calibrate`)") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ReferencePinsError(f"{path}: not a reference pins file: {exc}") from None
    pins = doc.get("pins") if isinstance(doc, dict) else None
    try:
        arr = np.asarray(pins, np.float64)
    except (TypeError, ValueError):
        arr = np.zeros((0,))
    if arr.ndim != 2 or arr.shape[1:] != (2,) or len(arr) == 0 or not np.isfinite(arr).all():
        raise ReferencePinsError(f"{path}: 'pins' must be a non-empty list of finite [x, y] pairs")
    return arr.astype(np.float32)
