"""Tracking a frame with no frame before it: a recorded tap, where the whole skin may have slid,
turned and spread since the reference was taken (a published data set's independent frames).

:class:`inhand.edge.track.PinTracker` follows pins from frame to frame and starts each frame
from where the pins were; on an independent frame it starts from the reference, and a skin
that slid by half a pitch (the 331-pin TacTip set: median 0.54 pitch, p90 1.26, turned by up
to 7 degrees, spread by several per cent in a deep tap) gives it wrong first matches. Here:

1. :func:`align_similarity`: the shift, turn and scale that best lay the reference on the
   frame's blobs: for a few turns and scales, every reference pin votes for the offsets to
   the blobs near it; the offset most of them agree on wins (a shift by one lattice pitch
   loses the rows that leave the layout); refined by a least-squares similarity
   (Umeyama/Procrustes) on the nearest blobs;
2. :func:`track_free`: matching that grows from the sure matches: a pin whose nearest blob is
   close and clearly nearer than the next is matched, a match that disagrees with its matched
   neighbours by more than ``consistency`` pitches is dropped, and every other pin is
   predicted from its nearest matched neighbours' displacements (so a hole in the matches
   fills from its edge, over iterations); finally a one-to-one assignment around the
   prediction;
3. :func:`reference_from_taps`: the reference pins of a set of such frames when there is no
   frame at rest: the fullest frames matched to one of them by (1) and (2), so a pin the seed
   frame missed, or a slid frame, still lines up.

Pixels as in :mod:`inhand.edge.detect`: x right, y down.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.ndimage import uniform_filter
from scipy.spatial import cKDTree

from inhand.edge.track import ReferencePinsError, assign, canonical_order, pitch_of

__all__ = ["align_similarity", "reference_from_taps", "similarity", "track_free"]


def similarity(points: np.ndarray, centre: np.ndarray, angle: float, scale: float, shift: np.ndarray) -> np.ndarray:
    """``points`` (N, 2) turned by ``angle`` (radians, in image coordinates) and scaled by
    ``scale`` about ``centre``, then shifted by ``shift`` (2,) px."""
    c, s = math.cos(angle), math.sin(angle)
    m = scale * np.array([[c, -s], [s, c]])
    return (np.asarray(points, np.float64) - centre) @ m.T + centre + shift


def align_similarity(reference: np.ndarray, centres: np.ndarray, pitch: float, *, max_shift: float = 1.6,
                     max_deg: float = 8.0, step_deg: float = 2.0,
                     scales: tuple[float, ...] = (0.97, 1.0, 1.03, 1.06, 1.09, 1.12),
                     refine: int = 5) -> np.ndarray:
    """The reference pins (N, 2) px laid on a frame's blob centres (M, 2) px by the best
    shift (up to ``max_shift`` pitches), turn (``±max_deg``) and scale (``scales``) about the
    reference's centroid; see the module docstring. ``pitch``: the reference's pitch, px."""
    ref = np.asarray(reference, np.float64)
    c = np.asarray(centres, np.float64).reshape(-1, 2)
    centre = ref.mean(axis=0)
    if len(c) < 3:
        return ref.copy()
    tree = cKDTree(c)
    reach = max_shift * pitch
    bins = int(math.ceil(2 * max_shift / 0.1)) + 1  # offsets voted in tenths of a pitch
    candidates: list[tuple[float, float, float, np.ndarray]] = []  # (votes, angle, scale, shift)
    for scale in scales:
        for deg in np.arange(-max_deg, max_deg + 1e-9, step_deg):
            moved = similarity(ref, centre, math.radians(deg), scale, np.zeros(2))
            near = tree.query_ball_point(moved, reach)
            offsets = [c[j] - moved[i] for i, j in enumerate(near) if j]
            if not offsets:
                continue
            o = np.concatenate(offsets)
            h, xe, ye = np.histogram2d(o[:, 0], o[:, 1], bins=bins, range=[[-reach, reach], [-reach, reach]])
            votes = uniform_filter(h, 3, mode="constant")  # a peak spread by strain counts whole
            for _ in range(3):  # the three highest peaks: the true shift and its lattice neighbours
                k = np.unravel_index(int(np.argmax(votes)), votes.shape)
                shift = np.array([(xe[k[0]] + xe[k[0] + 1]) / 2, (ye[k[1]] + ye[k[1] + 1]) / 2])
                candidates.append((float(votes[k]), math.radians(deg), scale, shift))
                votes[max(k[0] - 3, 0):k[0] + 4, max(k[1] - 3, 0):k[1] + 4] = 0.0
    if not candidates:
        return ref.copy()
    # A shift by one lattice vector gathers nearly as many votes as the true one (all but a row
    # at the layout's edge): among the strongest candidates, the one that lays most pins on a
    # blob wins.
    candidates.sort(key=lambda cand: -cand[0])
    scored = []
    for votes_, angle, scale, shift in candidates[:12]:
        d, _ = tree.query(similarity(ref, centre, angle, scale, shift), distance_upper_bound=0.3 * pitch)
        scored.append((int(np.isfinite(d).sum()), votes_, angle, scale, shift))
    _, _, angle, scale, shift = max(scored, key=lambda s: (s[0], s[1]))
    for _ in range(refine):
        moved = similarity(ref, centre, angle, scale, shift)
        d, j = tree.query(moved, distance_upper_bound=0.35 * pitch)
        ok = np.isfinite(d)
        if ok.sum() < 3:
            break
        a, b = ref[ok], c[j[ok]]
        am, bm = a.mean(axis=0), b.mean(axis=0)
        u, sv, vt = np.linalg.svd((a - am).T @ (b - bm))
        rot = (u @ vt).T
        if np.linalg.det(rot) < 0:  # a reflection is no motion of a skin
            break
        angle = math.atan2(rot[1, 0], rot[0, 0])
        scale = float(sv.sum() / ((a - am) ** 2).sum())
        shift = bm - similarity(am[None], centre, angle, scale, np.zeros(2))[0]
    return similarity(ref, centre, angle, scale, shift)


def track_free(reference: np.ndarray, centres: np.ndarray, pitch: float, *, start: np.ndarray | None = None,
               iterations: int = 20, gate: float = 0.5, consistency: float = 0.45, final_gate: float = 0.45,
               neighbours: int = 6) -> tuple[np.ndarray, np.ndarray]:
    """Identify an independent frame's blobs ``centres`` (M, 2) px with the ``reference`` pins
    (N, 2) px: the blob index of each pin (N,) (-1: unseen) and each pin's position (N, 2) px
    (its blob's, or predicted from its neighbours when unseen). ``start``: where the pins are
    expected (default: :func:`align_similarity`). Gates in pitches; see the module docstring."""
    ref = np.asarray(reference, np.float64)
    c = np.asarray(centres, np.float64).reshape(-1, 2)
    n = len(ref)
    if len(c) < 3:
        return np.full(n, -1, np.int64), ref.copy()
    pred = align_similarity(ref, c, pitch) if start is None else np.asarray(start, np.float64).copy()
    tree = cKDTree(c)
    k = min(neighbours, n - 1)
    match = np.full(n, -1, np.int64)
    for _ in range(iterations):
        d, j = tree.query(pred, k=2)
        clear = (d[:, 0] < gate * pitch) & ((d[:, 1] > 2.0 * d[:, 0]) | (d[:, 1] > 0.75 * pitch))
        # one blob per pin: a blob two pins claim goes to the nearer one
        match = np.full(n, -1, np.int64)
        cand = np.flatnonzero(clear)
        cand = cand[np.argsort(d[cand, 0], kind="stable")]
        _, first = np.unique(j[cand, 0], return_index=True)
        match[cand[first]] = j[cand[first], 0]
        ok = match >= 0
        if ok.sum() <= k:
            break
        disp = c[np.maximum(match, 0)] - ref
        matched = cKDTree(ref[ok])
        # a match that disagrees with its matched neighbours is left out
        _, nn = matched.query(ref[ok], k=k + 1)
        neigh = disp[ok][nn[:, 1:]].mean(axis=1)
        wrong = np.linalg.norm(disp[ok] - neigh, axis=1) > consistency * pitch
        match[np.flatnonzero(ok)[wrong]] = -1
        ok = match >= 0
        if ok.sum() <= k:
            break
        matched = cKDTree(ref[ok])
        dd, nn = matched.query(ref, k=k)
        w = 1.0 / np.maximum(dd, 0.3 * pitch) ** 2
        field = (disp[ok][nn] * w[..., None]).sum(axis=1) / w.sum(axis=1, keepdims=True)
        new = ref + field
        new[ok] = c[match[ok]]
        done = np.allclose(new, pred, atol=1e-3)
        pred = new
        if done:
            break
    match = assign(pred, c, final_gate * pitch, tree)
    pins = pred.copy()
    seen = match >= 0
    pins[seen] = c[match[seen]]
    return match.astype(np.int64), pins


def reference_from_taps(frames: list[np.ndarray], *, count: int = 30, fullest: float = 90.0,
                        min_seen: float = 0.5) -> np.ndarray:
    """Reference pins (N, 2) float32 px, in :func:`inhand.edge.track.canonical_order`, from the
    blob centres [(M, 2) px] of independent taps, none of them at rest.

    The frames holding the most blobs (at least the ``fullest`` percentile of the counts: the
    shallow taps, which push no pin out of view) are the candidates; ``count`` of them, evenly
    spaced in the given order, are used. The one whose count is nearest that percentile is
    the seed layout; every other is matched to it by :func:`track_free` (a tap slides, turns
    and spreads the whole skin, so matching straight to the seed would lose rows). A seed blob
    matched in fewer than ``min_seen`` of the frames is dropped (glare, a crumb); a blob no
    seed pin took that recurs at one place of the skin (moved back by its matched neighbours'
    displacement) in at least ``min_seen`` of them is a pin the seed missed, and is added.
    Each pin: its per-pin median over the frames used.
    """
    sets = [np.asarray(f, np.float64).reshape(-1, 2) for f in frames]
    counts = np.array([len(c) for c in sets])
    if not sets or counts.max() < 3:
        raise ReferencePinsError("the frames hold fewer than 3 pins: is the camera seeing the sensor?")
    top = float(np.percentile(counts, fullest))
    full = np.flatnonzero(counts >= top)
    if len(full) > count:
        full = full[np.linspace(0, len(full) - 1, count).round().astype(int)]
    seed = sets[int(full[np.argmin(np.abs(counts[full] - top))])]
    pitch = pitch_of(seed)
    stack = np.full((len(full), len(seed), 2), np.nan)
    first = np.zeros((0, 2))  # blobs no seed pin took, moved back onto the seed's layout
    members: list[list[np.ndarray]] = []
    for row, f in enumerate(full):
        c = sets[f]
        match, where = track_free(seed, c, pitch)
        ok = match >= 0
        stack[row, ok] = c[match[ok]]
        unused = np.ones(len(c), bool)
        unused[match[ok]] = False
        left = c[unused]
        if len(left) == 0:
            continue
        _, j = cKDTree(where).query(left)
        back = left - (where - seed)[j]
        cand = assign(back, first, 0.35 * pitch) if len(first) else np.full(len(left), -1)
        for blob, k in zip(left[cand >= 0], cand[cand >= 0], strict=True):
            members[k].append(blob)
        first = np.concatenate([first, back[cand < 0]])
        members.extend([b] for b in left[cand < 0])
    need = min_seen * len(full)
    keep = np.isfinite(stack[:, :, 0]).sum(axis=0) >= need
    pins = [np.nanmedian(stack[:, keep], axis=0).reshape(-1, 2)]
    added = [np.median(np.array(m), axis=0) for m in members if len(m) >= need]
    if added:
        pins.append(np.array(added))
    ref = np.concatenate(pins)
    if len(ref) < 3:
        raise ReferencePinsError("the frames do not agree on the pins (fewer than 3 seen in most of them)")
    return ref[canonical_order(ref)].astype(np.float32)
