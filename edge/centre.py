"""Sub-pixel pin centres: a windowed centroid iterated to its fixed point.

The detector's first estimate of a pin's centre is its blob's centroid weighted by the
flattened intensity above the threshold (:mod:`inhand.edge.detect`). That estimate throws the
pin's skirt away (everything below the threshold) and so depends on where the threshold cuts
a sampled, blurred, noisy profile: small pins, ring-lit or domed pins, defocus and JPEG move it
by a few hundredths of a pixel up to a tenth (``bench.edge``'s unkind table).

:func:`refine_centres` instead weighs the flattened frame (the frame minus its background, so
the light of the pin alone, skirt included) by a smooth window centred on the current estimate,
``w = b(dx) * b(dy)``, ``b(u) = max(0, 1 - u**2 / R**2)**2`` (a product of biweights,
separable; dx, dy = offsets from the estimate, R = the frame's mean blob equivalent radius plus
``margin`` px), takes the weighted centroid as the new estimate and
repeats. For a pin whose light is point-symmetric about its centre (any radial profile, an
ellipse, blur, even a constant background left under it) the centre is the fixed point of that
step, whatever the threshold was; the window's weight falls to zero smoothly, so pixels at its
edge do not pull the estimate towards pixel centres, and it is small enough that the
neighbouring pins' light stays out. A plain step shrinks the error of its estimate by a factor
kappa (the centroid's derivative with respect to the window's position, ~0.3 here); each step
here divides its move by ``1 - kappa``, kappa measured from the light's second moment under the
window, so that one step lands (to first order) where the plain iteration converges.

Cost: one gather of a (K, P, P) patch per frame (P = 2 * ceil(R + 0.5) + 1) and three batched
products; 0.1-0.2 ms for 127-331 pins on one core of the shared development machine, a third to a
half of the detector's own time, hence :class:`inhand.edge.detect.DetectParams`'s ``centre``
chooses it (``bench.edge --detect centre=refine`` measures both).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["refine_centres"]

# Sub-pixel offsets of a window's centre are quantised to 1/_BINS px for the weight tables;
# the step is then computed from the quantised centre, so this costs no accuracy.
_BINS = 64
_TABLES: dict[tuple[int, int], tuple[np.ndarray, np.ndarray]] = {}


def _tables(half: int, r_q: int) -> tuple[np.ndarray, np.ndarray]:
    """Per quantised offset o (-1..1 px in 1/_BINS steps) and patch column: ``(2 * _BINS + 1,
    3, P)`` the biweight ``w``, ``w * u`` and ``4 / R**2 * a * u**2`` (u = column - o,
    a = max(0, 1 - u**2 / R**2), R = r_q / 4 px), and the offsets o themselves."""
    key = (half, r_q)
    t = _TABLES.get(key)
    if t is None:
        r = r_q / 4.0
        o = np.arange(-_BINS, _BINS + 1, dtype=np.float64)[:, None] / _BINS
        u = np.arange(-half, half + 1, dtype=np.float64)[None, :] - o
        a = np.maximum(1.0 - u * u / (r * r), 0.0)
        t = (np.stack([a * a, a * a * u, 4.0 / (r * r) * a * u * u], axis=1).astype(np.float32),
             o[:, 0].astype(np.float32))
        if len(_TABLES) < 256:
            _TABLES[key] = t
    return t


def refine_centres(
    flat: np.ndarray, centres: np.ndarray, areas: np.ndarray, margin: float = 1.5, steps: int = 1,
) -> np.ndarray:
    """Refined centres (K, 2) float32 (x, y) px, in ``flat``'s pixels.

    ``flat``: (H, W) uint8, the frame minus its background (0 where there is nothing);
    ``centres``: (K, 2) first estimates (x, y) px; ``areas``: (K,) px², the blobs' areas (the
    window's radius R is their mean equivalent radius + ``margin``, quantised to 1/4 px). A
    centre that would leave its patch (a blob cut by the frame) keeps its first estimate.
    """
    k = centres.shape[0]
    if k == 0 or steps <= 0:
        return centres
    h, w = flat.shape
    r_q = int(round(4.0 * (math.sqrt(float(areas.sum()) / (k * math.pi)) + margin)))
    half = int(math.ceil(r_q / 4.0 + 0.5))
    size = 2 * half + 1
    if size > min(h, w):
        return centres
    table, offsets = _tables(half, r_q)
    # x of the K pins, then y: every step works on both axes at once
    c = centres.T.ravel()
    ci = np.rint(c).astype(np.intp)
    inner = (ci[:k] >= half) & (ci[:k] < w - half) & (ci[k:] >= half) & (ci[k:] < h - half)
    if not inner.all():  # a blob cut by the frame keeps its estimate
        out = centres.astype(np.float32, copy=True)
        out[inner] = refine_centres(flat, centres[inner], areas[inner], margin, steps)
        return out
    # (K, P, P) [pin, row, col] patches: a strided view of every P x P window, indexed
    sr, sc = flat.strides
    views = np.ndarray((h - size + 1, w - size + 1, size, size), np.uint8, flat, 0, (sr, sc, sr, sc))
    ci -= half
    patch = views[ci[k:], ci[:k]].astype(np.float32)
    ci += half
    off = c - ci  # the estimate's offsets from each patch's centre pixel
    light = np.empty((2 * k, size, 1), np.float32)
    for _ in range(steps):
        b = (off * _BINS + (_BINS + 0.5)).astype(np.intp)  # bins of the quantised estimate
        tab = table.take(b, axis=0)  # (2K, 3, P): biweights about it (zero, and flat, at R), ...
        # light per column (rows weighted), then light per row (columns weighted)
        np.matmul(tab[k:, :1, :], patch, out=light[:k].transpose(0, 2, 1))
        np.matmul(patch, tab[:k, 0, :, None], out=light[k:])
        # The windowed centroid's offset S1 / S0, divided by 1 - kappa (kappa = d(centroid) /
        # d(estimate) for a symmetric pin, from the biweight's derivative and the light's
        # second moment): one step lands where the plain iteration converges (to first order).
        s = np.matmul(tab, light)  # (2K, 3, 1): S0, S1, kappa * S0
        s0, s1, m2 = s[:, 0, 0], s[:, 1, 0], s[:, 2, 0]
        off = offsets.take(b) + s1 / np.maximum(s0 - m2, np.float32(0.2) * s0 + np.float32(1e-6))
        np.minimum(np.maximum(off, -1.0, out=off), 1.0, out=off)
    return (ci + off).astype(np.float32).reshape(2, k).T.copy()
