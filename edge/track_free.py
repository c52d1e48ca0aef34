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
2. :func:`track_free`: matching that grows from the sure matches: the pins whose nearest blob
   is within ``sure`` pitches of the alignment and clearly nearer than the next are matched;
   of them only the largest piece whose neighbours agree (displacements within
   ``consistency`` pitches) is kept, since a tilted deep tap strains one side of the skin by
   more than half a pitch beyond the similarity and that side would otherwise be matched one
   lattice step off, consistently with itself; then ring by ring from that piece's border,
   every pin next to it is predicted by a locally affine fit of its matched neighbours'
   displacements and matched when a free blob is clearly nearest, within the first of
   :data:`GATES`, then, where that stalls (a contact spreads the skin under it by more than a
   locally affine field follows), within the next ones; finally a one-to-one assignment
   around the predictions, among the blobs not taken;
3. :func:`reference_from_taps`: the reference pins of a set of such frames when there is no
   frame at rest: the fullest frames matched to one of them by (1) and (2), so a pin the seed
   frame missed, or a slid frame, still lines up.

Pixels as in :mod:`inhand.edge.detect`: x right, y down.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.ndimage import uniform_filter
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from inhand.edge.track import Candidates, ReferencePinsError, assign, canonical_order, pitch_of

__all__ = ["align_similarity", "reference_from_taps", "similarity", "track_free"]

# track_free: the growth's gates, pitches, each tried where the one before stalls
GATES = (0.35, 0.45, 0.55, 0.65, 0.75)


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
            o = _offsets(tree, c, moved, reach)
            if len(o) == 0:
                continue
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


def _offsets(tree: cKDTree, c: np.ndarray, moved: np.ndarray, reach: float, k: int = 16) -> np.ndarray:
    """(K, 2) px: every offset from a point of ``moved`` to a blob of ``c`` within ``reach``."""
    k = min(k, len(c))
    d, j = tree.query(moved, k=k, distance_upper_bound=reach)
    d, j = d.reshape(len(moved), k), j.reshape(len(moved), k)
    if k < len(c) and np.isfinite(d[:, -1]).any():  # more than k within reach: all of them
        near = tree.query_ball_point(moved, reach)
        return np.array([c[b] - moved[a] for a, bs in enumerate(near) for b in bs]).reshape(-1, 2)
    ok = np.isfinite(d)
    return c[j[ok]] - moved[np.nonzero(ok)[0]]


def track_free(reference: np.ndarray, centres: np.ndarray, pitch: float, *, start: np.ndarray | None = None,
               sure: float = 0.25, consistency: float = 0.3, gates: tuple[float, ...] = GATES,
               final_gate: float = 0.45, neighbours: int = 6, rounds: int = 40) -> tuple[np.ndarray, np.ndarray]:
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
    used = np.zeros(len(c), bool)
    match = _clear(c, pred, np.arange(n), sure * pitch, used)
    ok = match >= 0
    if ok.sum() < 3:
        return np.full(n, -1, np.int64), pred
    # The sure matches that agree with their neighbours, in one piece: a region of the skin
    # strained by more than half a pitch beyond the similarity is matched one lattice step off,
    # consistently within itself but not across its border with the rest.
    pairs = cKDTree(ref).query_pairs(1.5 * pitch, output_type="ndarray")
    disp = np.where(ok[:, None], c[np.maximum(match, 0)] - ref, 0.0)
    a, b = pairs[:, 0], pairs[:, 1]
    agree = ok[a] & ok[b] & (np.linalg.norm(disp[a] - disp[b], axis=1) < consistency * pitch)
    _, piece = connected_components(coo_matrix((np.ones(int(agree.sum())), (a[agree], b[agree])), shape=(n, n)),
                                    directed=False)
    largest = np.argmax(np.bincount(piece[ok]))
    match[ok & (piece != largest)] = -1
    used[match[match >= 0]] = True
    for gate in gates:  # grow ring by ring from the piece's border; where it stalls, wider
        for _ in range(rounds):
            ok = match >= 0
            todo = np.flatnonzero(~ok)
            if todo.size == 0 or ok.sum() < 3 or used.all():
                break
            have = np.flatnonzero(ok)
            dd, nn = cKDTree(ref[have]).query(ref[todo], k=min(neighbours, have.size))
            edge = dd[:, 0] < 1.5 * pitch
            if not edge.any():
                break
            todo, dd, nn = todo[edge], dd[edge], nn[edge]
            pred[todo] = ref[todo] + _affine(ref[todo], ref[have][nn], c[match[have]][nn] - ref[have][nn], dd, pitch)
            got = _clear(c, pred, todo, gate * pitch, used)
            if not (got >= 0).any():
                break
            match[got >= 0] = got[got >= 0]
            used[got[got >= 0]] = True
    ok = match >= 0
    pred[ok] = c[match[ok]]
    todo, free = np.flatnonzero(~ok), np.flatnonzero(~used)
    if todo.size and free.size:  # the rest: one-to-one around the prediction, blobs not yet taken
        late = assign(pred[todo], c[free], final_gate * pitch)
        match[todo[late >= 0]] = free[late[late >= 0]]
    pins = pred.copy()
    seen = match >= 0
    pins[seen] = c[match[seen]]
    return match.astype(np.int64), pins


def _clear(c: np.ndarray, pred: np.ndarray, pins: np.ndarray, gate: float, used: np.ndarray) -> np.ndarray:
    """(N,) the blob of each of ``pins`` whose nearest blob not yet ``used`` lies within ``gate`` px
    of its prediction and clearly nearer than the next free one; one pin per blob (the
    nearer); -1 else."""
    out = np.full(len(pred), -1, np.int64)
    free = np.flatnonzero(~used)
    if free.size < 2:
        return out
    d, j = cKDTree(c[free]).query(pred[pins], k=2)
    clear = (d[:, 0] < gate) & ((d[:, 1] > 1.5 * d[:, 0]) | (d[:, 1] > 1.5 * gate))
    cand = np.flatnonzero(clear)
    cand = cand[np.argsort(d[cand, 0], kind="stable")]
    _, first = np.unique(j[cand, 0], return_index=True)
    out[pins[cand[first]]] = free[j[cand[first], 0]]
    return out


def _affine(at: np.ndarray, where: np.ndarray, disp: np.ndarray, dist: np.ndarray, pitch: float) -> np.ndarray:
    """(K, 2) displacements at ``at`` (K, 2) px from those ``disp`` (K, k, 2) of neighbours at
    ``where`` (K, k, 2), ``dist`` (K, k) px away: a weighted locally affine fit (its slope
    shrunk towards none, so that two neighbours in a row do not extrapolate wildly)."""
    w = 1.0 / np.maximum(dist, 0.3 * pitch) ** 2
    rel = (where - at[:, None, :]) / pitch
    x = np.concatenate([np.ones(rel.shape[:2] + (1,)), rel], axis=2)
    xtw = x.transpose(0, 2, 1) * w[:, None, :]
    lhs = xtw @ x + np.diag([1e-9, 0.5, 0.5]) * w.sum(axis=1)[:, None, None]
    coef: np.ndarray = np.linalg.solve(lhs, xtw @ disp)[:, 0, :]
    return coef


def reference_from_taps(frames: list[np.ndarray], *, count: int = 30, fullest: float = 90.0,
                        min_seen: float = 0.5) -> np.ndarray:
    """Reference pins (N, 2) float32 px, in :func:`inhand.edge.track.canonical_order`, from the
    blob centres [(M, 2) px] of independent taps, none of them at rest.

    The frames holding the most blobs (at least the ``fullest`` percentile of the counts: the
    shallow taps, which push no pin out of view) are the candidates; ``count`` of them, evenly
    spaced in the given order, are used (when fewer reach that percentile, the ``count``
    fullest). The one whose count is nearest that percentile is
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
    if len(full) < count:  # too few at the top to outvote a glint: the fullest ``count``
        full = np.sort(np.argsort(-counts, kind="stable")[:count])
    if len(full) > count:
        full = full[np.linspace(0, len(full) - 1, count).round().astype(int)]
    seed = sets[int(full[np.argmin(np.abs(counts[full] - top))])]
    pitch = pitch_of(seed)
    stack = np.full((len(full), len(seed), 2), np.nan)
    candidates = Candidates(0.35 * pitch)  # grouped where they stand moved back onto the seed's layout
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
        candidates.add(left, left - (where - seed)[j])
    ref, _, _ = candidates.consensus(stack, min_seen * len(full))
    if len(ref) < 3:
        raise ReferencePinsError("the frames do not agree on the pins (fewer than 3 seen in most of them)")
    return ref[canonical_order(ref)].astype(np.float32)
