"""Corner refinement by fitting a model of the marker's edge profile: unbiased under defocus and uneven light.

Outwards across each side of a marker the image crosses, in order, the rows of the marker's pattern, its
black border (one cell wide), the white platform margin and, at the platform's edge, whatever lies behind
the platform. The profiles are read along the image of the marker plane's normal to the side (so that the
pattern's cell boundaries and the other sides' edges run beside them, as without perspective), a few
sub-profiles about a pixel apart along the side averaged into one. Blurred by the lens, with the light
varying smoothly over the marker, each profile is modelled as

    y(s) = c0 + c1 s + a0 Phi((s - e) / sigma) + ap Phi((s - e - mu m) / sigma)
           + r sigma R((s - e - mu m) / sigma) + sum_k ak Phi((s - e + k b) / sigma)

(Phi the normal distribution function, R(z) = z Phi(z) + phi(z) a ramp blurred): a linear background (a smooth
fall-off or a specular highlight across the edge), the marker's outer edge at e, the platform edge at its
printed distance m from it (mu = 1; with a tolerance, mu is fitted per side, for platforms cut off their
outline) with, for blurred markers and those a highlight clips, a slope of its own behind it (a highlight on
the platform ends at its edge, and whatever lies behind is lit in its own way; for a marker no highlight
clips, held near the platform's slope by a prior), and the edges between the border and the pattern's cell
rows at k b (b the border width), all blurred by one Gaussian of sigma px estimated per marker (reading
included: a sample read between pixel centres by linear interpolation is blurred more than one at a centre, by
t (1 - t) px^2 along each axis, t its fraction of a pixel; each sample's own share is added). The distances
come from the marker's image homography, first from the detector's corners, then from the edges found. A
neighbouring edge is modelled only where the blur reaches it; each profile is fitted only as far as the model
holds (short of an unmodelled edge, and only just past the platform edge). The levels c and a are free per
profile (pattern, background and links differ along a side); e per profile, sigma per marker (and mu per side)
are found by Gauss-Newton with the levels projected out (variable projection) and the profiles' edge positions
eliminated by their Schur complement. The per-profile work (reading the profiles off the image, the model's
columns, their Gram matrices, the levels' elimination, the Gauss-Newton system) is compiled (numba).

Saturated pixels are left out. Where they clip a profile near its edge, the step height at the edge is
taken from the unclipped profiles (a plane over the marker: a highlight adds light to black and white
alike, so it leaves the step height alone), which keeps the clipped profile's edge determined by the part
of the step that is left. A side with too few profiles that fit is weak: it is reported, not trusted.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from functools import cache
from typing import TYPE_CHECKING

import numpy as np
from numba import njit

if TYPE_CHECKING:
    from ..camera.model import CameraModel


_INV_SQRT_2PI = 1.0 / math.sqrt(2.0 * math.pi)
#: variance added to the optical blur by the pixels' area (1/12) and by bilinear sampling (1/6 on average)
SAMPLING_VAR_PX2 = 0.25
#: grey level from which a pixel counts as saturated
SATURATED = 254.0
#: how far past the platform edge the window runs, in blur sigmas: far enough to see the level and slope
#: behind the platform, not so far that clutter behind it (a link's end, another platform) comes in
PLATFORM_REACH = 2.5
#: an unmodelled edge stays this many blur sigmas outside the window
CLEAR = 2.5
#: Gauss-Newton iterations at most, and the edge step (px) below which the fit has converged
ITERS = 7
#: the light's own slope behind the platform edge is fitted for markers blurred at least this much (px, the
#: first estimate of the blur with the sampling's) or clipped by a highlight: it takes out the pull of the light
#: behind the platform under defocus and highlights, but it costs precision on sharp and on small markers
RAMP_SIGMA_PX = 1.0
#: width of the prior on that slope's change for a marker no highlight clips (grey levels per px, in units of
#: one sample's noise)
RAMP_TOL = 1.0
#: convergence: the largest edge step (px), and that of a clipped profile (Gauss-Newton leaves about a tenth
#: of it, below a clipped profile's own noise)
TOL_PX = 2e-2
TOL_CLIPPED_PX = 0.1
#: and the blur's relative step
TOL_SIGMA = 1e-2
#: the neighbours are placed anew when a corner of the quad through the edges moved more than this (px)
RELOCATE_PX = 0.1
#: sample spacing along the profiles: half the blur sigma, within these bounds (px)
H_MIN = 0.5
H_MAX = 2.0
#: sub-profiles per profile: one per GROUP_PX of the marker's side, at most GROUP_MAX
GROUP_PX = 14.0
GROUP_MAX = 12
#: relative width of the prior on a clipped profile's step height at the edge (from the other profiles)
AMP_TOL_CLIPPED = 0.005
# unit-square corners and outward normals of its sides (side k from corner k to corner k + 1)
_SQUARE = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
_SQUARE_OUT = np.array([[0.0, -1.0], [1.0, 0.0], [0.0, 1.0], [-1.0, 0.0]])
_NEXT = [1, 2, 3, 0]  # the next corner of each (np.roll costs more)


@dataclass(frozen=True)
class MarkerLayout:
    """The printed geometry around a marker's outer edge, as fractions of the marker side.

    border : width of the black border (1 cell of markerSize + 2; 1/6 for 4x4 dictionaries)
    margin : white platform margin beyond the marker (1/9 for 9 mm markers on 11 mm platforms); None when
        the marker has no platform edge nearby (printed on a large sheet)
    margin_tolerance : how far off (relative) each side's margin may be, e.g. 0.3 for platforms cut by hand;
        0 holds the margin as given (the most precise under strong blur, when the platforms are cut true)
    """

    border: float = 1.0 / 6.0
    margin: float | None = 1.0 / 9.0
    margin_tolerance: float = 0.0


#: reads profiles at offsets (P, N) along them, ascending along each -> (grey levels, usable samples, saturated
#: samples, and the blur each sample's interpolation adds across the edge less its mean, SAMPLING_VAR_PX2's 1/6,
#: in px^2, or None: all alike), (P, N) each
Sampler = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]]
#: given the first estimates of (edge (P,), usable (P,), sigma per marker): new neighbour distances
#: (inner_px, platform_px), or None to keep them
Relocate = Callable[[np.ndarray, np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray | None] | None]


@dataclass(frozen=True)
class ProfileFit:
    """Result of ``fit_profiles``.

    edge : (P,) edge position per profile (px along the profile)
    sigma : (n_markers,) blur of each marker's edges (Gaussian sigma across the edge in px, sampling included)
    margin_scale : (n_sides,) fitted platform-edge distance over the nominal one, per side
    amplitude : (P,) step height at the edge (grey levels)
    rms : (P,) residual RMS per profile (grey levels)
    info : (P,) information about ``edge`` per unit noise variance (1 / variance times noise^2)
    usable : (P,) profiles that fit the model
    clipped : (P,) profiles with saturated samples near the edge (their step height is taken from the others)
    noise : residual RMS over the usable profiles (grey levels)
    """

    edge: np.ndarray
    sigma: np.ndarray
    margin_scale: np.ndarray
    amplitude: np.ndarray
    rms: np.ndarray
    info: np.ndarray
    usable: np.ndarray
    clipped: np.ndarray
    noise: float


@dataclass(frozen=True)
class EdgeRefinement:
    """Result of ``refine_corners_model`` for one marker.

    corners_px, corners_ideal_px : (4, 2) refined corners (distorted and ideal pinhole pixels)
    edge_rms_px : RMS distance of the edge points to their lines
    blur_px : estimated optical blur (Gaussian sigma of the point-spread function, px)
    corner_sigma_px : 1-sigma uncertainty of a corner coordinate propagated from the edge lines (px)
    weak_sides : sides (k: corner k -> k + 1) with too few profiles that fit the model
    """

    corners_px: np.ndarray
    corners_ideal_px: np.ndarray
    edge_rms_px: float
    blur_px: float
    corner_sigma_px: float
    weak_sides: tuple[int, ...] = ()


#: floating-point licence for the compiled sums: reassociation (vectorised reductions) and fused multiply-adds
_SUMS = {"reassoc", "contract"}

# Abramowitz & Stegun 7.1.26 (|error| < 1.5e-7): the normal distribution function from the density's exp
_AS_P = 0.3275911 / math.sqrt(2.0)
_AS_A = (0.254829592, -0.284496736, 1.421413741, -1.453152027, 1.061405429)


def _normal(z: float) -> tuple[float, float]:
    """(density phi(z), distribution Phi(z)) of the standard normal distribution at one z (also compiled:
    ``_normal_c``, for the kernels)."""
    ex = math.exp(-0.5 * z * z)
    t = 1.0 / (1.0 + _AS_P * abs(z))
    a1, a2, a3, a4, a5 = _AS_A
    tail = (0.5 * ex) * (t * (a1 + t * (a2 + t * (a3 + t * (a4 + t * a5)))))  # Phi(-|z|)
    return ex * _INV_SQRT_2PI, (1.0 - tail if z >= 0 else tail)


_normal_c = njit(cache=True, error_model="numpy", fastmath=_SUMS)(_normal)


_NO_ROOT = np.zeros((0, 0))  # no per-sample blur (see ``_model_gram``)
_NO_PLATFORM = np.zeros(0)
_NO_INNER = np.zeros((0, 0))

# a Gaussian peak of width x (in half-windows) seen in a window of half-width 1 looks x (2 Phi(1/x) - 1) wide
_TRUNC_TRUE = np.linspace(0.02, 1.2, 60)
_TRUNC_SEEN = _TRUNC_TRUE * (2.0 * np.array([_normal(1.0 / x)[1] for x in _TRUNC_TRUE.tolist()]) - 1.0)


def side_lengths_px(quad: np.ndarray) -> list[float]:
    """Lengths (px) of the sides of a quad (4, 2), side k from corner k to corner k + 1 (on Python floats:
    numpy costs more per call than these few products)."""
    pts = np.asarray(quad, dtype=np.float64).reshape(4, 2).tolist()
    out = []
    for (x0, y0), (x1, y1) in zip(pts, pts[1:] + pts[:1], strict=True):
        dx, dy = x1 - x0, y1 - y0
        out.append(math.sqrt(dx * dx + dy * dy))
    return out


def mean_side_px(quad: np.ndarray) -> float:
    """Mean side length (px) of a quad (4, 2)."""
    s = side_lengths_px(quad)
    return (s[0] + s[1] + s[2] + s[3]) / 4


def _median(x: np.ndarray) -> float:
    """Median of a non-empty 1-D array (np.median costs more than a partition on short arrays)."""
    lo, hi = (x.size - 1) // 2, x.size // 2
    part = np.partition(x, (lo, hi))
    return 0.5 * float(part[lo] + part[hi])


def centroid_edges(
    s: np.ndarray, y: np.ndarray, valid: np.ndarray, reach: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Plain edge location per profile sampled at offsets ``s`` (N,), evenly spaced: the centroid of the
    positive derivative around its peak within ``|s| <= reach``.

    Returns (edge (P,), blur estimate (P,) from the derivative's height and area, found (P,))."""
    return _centroid_kernel(np.asarray(s, dtype=np.float64), np.ascontiguousarray(y, dtype=np.float64),
                            np.ascontiguousarray(valid, dtype=np.bool_), float(reach), _TRUNC_SEEN, _TRUNC_TRUE)


@njit(cache=True, error_model="numpy")
def _centroid_kernel(s: np.ndarray, y: np.ndarray, valid: np.ndarray, reach: float, seen: np.ndarray,
                     true: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``centroid_edges`` in compiled loops (``seen``, ``true``: the truncated peak's width curve)."""
    P, N = y.shape
    h = s[1] - s[0]
    M = N - 2
    sm = s[1:-1]
    span = 0.5 * (sm[-1] - sm[0])
    d = np.empty((P, M))
    centre = np.empty(P)
    peak = np.empty(P)
    ratio = np.empty(P)
    for p in range(P):
        best, at, total = -np.inf, 0, 0.0
        for j in range(M):
            v = max(y[p, j + 2] - y[p, j], 0.0) * (1.0 if valid[p, j + 2] and valid[p, j] else 0.0) / (2 * h)
            d[p, j] = v
            total += v
            score = v if abs(sm[j]) <= reach else -1.0  # the highest derivative within reach
            if score > best:
                best, at = score, j
        peak[p], centre[p] = d[p, at], sm[at]
        # the area under the derivative's peak is the step height, its ratio to the peak height the width (the
        # window cuts off the tails of a wide peak: undone through the ratio's known curve)
        ratio[p] = total * h / max(peak[p], 1e-9) * _INV_SQRT_2PI / span
    width = np.maximum(np.interp(ratio, seen, true) * 0.5 * (sm[-1] - sm[0]), 0.3)
    half = min(max(np.median(width), 0.7), 6.0) * 1.5
    ok = np.empty(P, np.bool_)
    for p in range(P):
        for _ in range(3):
            tot, num = 0.0, 0.0
            for j in range(M):
                if abs(sm[j] - centre[p]) <= half:
                    tot += d[p, j]
                    num += d[p, j] * sm[j]
            if tot > 0:
                centre[p] = num / max(tot, 1e-12)
        ok[p] = peak[p] > 0 and abs(centre[p]) <= reach
    return centre, width, ok


def _windows(sigma: np.ndarray, inner_px: np.ndarray | None, platform_px: np.ndarray | None
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Where the model holds on each profile, (lo, hi) relative to the edge, and which neighbouring edges
    it models, (P, 1 + K) (column 0 the platform edge, then the cell rows), for the blur sigma (P,) along
    the profiles: about 4 sigma each way. Inside the marker, the edges between the border and the cell rows
    of the pattern (inner_px (P, K), ascending) are modelled as far as the blur reaches them, and the window
    ends CLEAR sigma short of the first one that is not (but not before the last modelled one). Outside,
    the platform edge is modelled when a platform cut up to 40 % narrow would reach the window, and the
    window then runs PLATFORM_REACH sigma past it."""
    P = sigma.size
    inner = _NO_INNER if inner_px is None else np.ascontiguousarray(inner_px, dtype=np.float64).reshape(P, -1)
    plat = _NO_PLATFORM if platform_px is None else np.ascontiguousarray(platform_px, dtype=np.float64)
    return _windows_kernel(np.ascontiguousarray(sigma, dtype=np.float64), inner, plat, platform_px is not None)


@njit(cache=True)
def _nan_min(a: float, b: float) -> float:
    """np.minimum of two floats: NaN when either is."""
    return a if a != a or a < b else b


@njit(cache=True)
def _nan_max(a: float, b: float) -> float:
    """np.maximum of two floats: NaN when either is."""
    return a if a != a or a > b else b


@njit(cache=True, error_model="numpy")
def _windows_kernel(sigma: np.ndarray, inner: np.ndarray, plat: np.ndarray, platform: bool
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``_windows`` per profile (inner (P, K), K may be 0; plat (P,) when ``platform``)."""
    P, K = sigma.size, inner.shape[1]
    lo = np.empty(P)
    hi = np.empty(P)
    edges = np.zeros((P, 1 + K))
    for p in range(P):
        sg = sigma[p]
        core = 4.0 * sg + 2.0
        lo[p] = -core
        if K:
            # model the first k rows, k the smallest count whose next row is clear of the core window (K when
            # none is); between the last modelled row (0: the edge) and the next (inf: none)
            k = K
            for j in range(K):
                if inner[p, j] - (CLEAR + 3.0) * sg >= 1.0:
                    k = j
                    break
            ls = 0.0 if k == 0 else inner[p, k - 1]
            nx = np.inf if k == K else inner[p, k]
            reach = _nan_min(core if k == 0 else ls + CLEAR * sg, nx - CLEAR * sg)
            lo[p] = -_nan_max(reach, ls)
            for j in range(k):
                edges[p, 1 + j] = 1.0
        hi[p] = core
        if platform:
            far = 0.6 * plat[p] - CLEAR * sg
            if far < core:  # a platform cut 40 % narrow would reach the window
                hi[p] = plat[p] + PLATFORM_REACH * sg
                edges[p, 0] = 1.0
            else:
                hi[p] = _nan_min(core, far)
    return lo, hi, edges


def _offsets(sigma: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Sample offsets covering every window (with 15 % to spare), about sigma / 2 apart."""
    h = min(max(0.5 * float(sigma.min()), H_MIN), H_MAX)
    n_lo, n_hi = int(math.ceil(-1.15 * float(lo.min()) / h)), int(math.ceil(1.15 * float(hi.max()) / h))
    return np.arange(-n_lo, n_hi + 1) * h


def _amplitude_plane(pos: np.ndarray, amp: np.ndarray, ok: np.ndarray) -> np.ndarray:
    """Step height predicted at every profile from a plane through the heights of the ``ok`` profiles (the
    light over a marker changes smoothly; a highlight adds to black and white alike)."""
    if ok.sum() < 6:
        return np.full(amp.shape, _median(amp[ok]) if ok.any() else 0.0)
    X = np.empty((len(pos), 3))
    X[:, 0], X[:, 1:] = 1.0, pos - pos[ok].mean(0)
    keep = ok
    for _ in range(2):
        Xw = X * keep[:, None]
        plane = X @ np.linalg.solve(Xw.T @ X + 1e-9 * np.eye(3), Xw.T @ amp)
        dev = np.abs(amp - plane)
        keep = ok & (dev <= 3.0 * 1.4826 * _median(dev[keep]) + 1e-6)
        if keep.sum() < 6:
            break
    return plane


@njit(cache=True)
def _eliminate_levels(gram: np.ndarray, nl: int, n_lev: int, lam: np.ndarray, expect: np.ndarray
                      ) -> tuple[np.ndarray, np.ndarray]:
    """Gaussian elimination of the levels from the Gram matrices of [levels' basis | data] (nb + 1, nb + 1, P)
    (a copy; the background's nl columns first, then the n_lev levels), with the step height's prior (one
    more observation, sqrt(lam) (a0 - expect) = 0, where lam > 0): leaves the data's residual in [nb, nb],
    and by back substitution the levels (n_lev, P). Compiled: a profile's few levels are loops, not calls."""
    G = gram.copy()
    nb = nl + n_lev
    P = G.shape[2]
    a_t = np.empty((n_lev, P))
    for p in range(P):
        if lam[p] > 0:
            G[nl, nl, p] += lam[p]
            G[nl, nb, p] += lam[p] * expect[p]
            G[nb, nl, p] += lam[p] * expect[p]
            G[nb, nb, p] += lam[p] * expect[p] ** 2
    for k in range(nb):
        for j in range(k + 1, nb + 1):
            for p in range(P):
                G[k, j, p] /= G[k, k, p]
        for i in range(k + 1, nb + 1):
            for j in range(k + 1, nb + 1):
                for p in range(P):
                    G[i, j, p] -= G[i, k, p] * G[k, j, p]
    for k in range(nb - 1, nl - 1, -1):
        for p in range(P):
            v = G[k, nb, p]
            for j in range(k + 1, nb):
                v -= G[k, j, p] * a_t[j - nl, p]
            a_t[k - nl, p] = v
    return G, a_t


@njit(cache=True)
def _project_off_levels(G: np.ndarray, C: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The Gauss-Newton system of the model's derivatives with the levels projected out: from the eliminated
    Gram matrices ``G`` (nb + 1, nb + 1, P, see ``_eliminate_levels``) and the derivatives' Gram terms with
    [levels | data | themselves] ``C`` (P, 3, nb + 4), the elimination's steps applied to them -> their Gram
    matrix (P, 3, 3) and their products with the data (P, 3)."""
    nb = G.shape[0] - 1
    P = G.shape[2]
    A = np.empty((P, 3, 3))
    g = np.empty((P, 3))
    ct = np.empty((3, nb))
    for p in range(P):
        for r in range(3):
            for k in range(nb):
                ct[r, k] = C[p, r, k]
        for k in range(nb - 1):
            for i in range(k + 1, nb):
                f = G[k, i, p]
                for r in range(3):
                    ct[r, i] -= f * ct[r, k]
        for r in range(3):
            v = C[p, r, nb]
            for k in range(nb):
                v -= ct[r, k] * G[k, nb, p]
            g[p, r] = v
            for q in range(3):
                v = C[p, r, nb + 1 + q]
                for k in range(nb):
                    v -= ct[r, k] * ct[q, k] / G[k, k, p]
                A[p, r, q] = v
    return A, g


@njit(cache=True, error_model="numpy", fastmath=_SUMS)
def _model_gram(S: np.ndarray, e: np.ndarray, dist: np.ndarray, sig_p: np.ndarray, root: np.ndarray,
                on: np.ndarray, ramp_on: np.ndarray, plat_k: int, nr: int, offsets: np.ndarray, span: float,
                ydev: np.ndarray, W: np.ndarray, ridge: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The model's columns at the samples S (P, N) for the edges e (P,) and the neighbours at ``dist``
    (ne, P) from them, and the Gram matrices of [levels' basis | data] with the ridge on their diagonal.

    The basis per profile: the background's constant and slope (offsets over ``span``), the ne edges' steps
    Phi(z) (where ``on``), the ramp behind the platform edge (column ``plat_k``; when nr), then the data about
    its mean ``ydev``; z = (s - e - dist) / sigma along the profile (``root`` (P, N): each sample's share of
    the blur, or an empty array: all alike). Returns (F (P, nb + 4, N): the basis and data, room left for
    the 3 derivative columns; z and phi (P, ne, N); the Gram matrices (nb + 1, nb + 1, P))."""
    P, N = S.shape
    ne = on.shape[1]
    nl = 2
    nb = nl + ne + nr
    with_root = root.shape[0] == P
    F = np.zeros((P, nb + 4, N))
    z = np.empty((P, ne, N))
    phi = np.empty((P, ne, N))
    gram = np.empty((nb + 1, nb + 1, P))
    for p in range(P):
        for n in range(N):
            inv = (root[p, n] if with_root else 1.0) / sig_p[p]
            F[p, 0, n] = 1.0
            F[p, 1, n] = offsets[n] / span
            F[p, nb, n] = ydev[p, n]
            rel = S[p, n] - e[p]
            for k in range(ne):
                zz = (rel - dist[k, p]) * inv
                ph, Ph = _normal_c(zz)
                z[p, k, n] = zz
                phi[p, k, n] = ph
                F[p, nl + k, n] = Ph * on[p, k]
                if nr and k == plat_k:  # the blurred ramp sigma (z Phi + phi) from the platform edge
                    F[p, nl + ne, n] = (zz * Ph + ph) / inv * (ramp_on[p] / span)
        for i in range(nb + 1):
            for j in range(i, nb + 1):
                v = 0.0
                for n in range(N):
                    v += F[p, i, n] * W[p, n] * F[p, j, n]
                gram[i, j, p] = v
                gram[j, i, p] = v
        for i in range(nb):
            gram[i, i, p] += ridge[p, i]
    return F, z, phi, gram


@njit(cache=True, error_model="numpy", fastmath=_SUMS)
def _model_step(F: np.ndarray, z: np.ndarray, phi: np.ndarray, root: np.ndarray, a_t: np.ndarray,
                on: np.ndarray, ramp_on: np.ndarray, plat_k: int, nr: int, kappa: np.ndarray, sig_p: np.ndarray,
                M: np.ndarray, span: float, free_sigma: bool, W: np.ndarray, G: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray]:
    """The Gauss-Newton system of (e, sigma, mu) per profile with the levels projected out: the model's
    derivatives, from the levels ``a_t`` (ne + nr, P) and the columns of ``_model_gram``, their Gram terms
    with [levels | data | themselves] taken through the levels' elimination ``G`` -> (A (P, 3, 3), g (P, 3)).
    Fills F's last 3 columns."""
    P, _, N = F.shape
    ne = on.shape[1]
    nb = F.shape[1] - 4
    with_root = root.shape[0] == P
    C = np.empty((P, 3, nb + 4))
    L = np.zeros((2 * ne, 3))
    for p in range(P):
        # the derivatives in terms of the phi (rows :ne) and z phi (rows ne:) columns, times -1 / sigma
        L[:] = 0.0
        for k in range(ne):
            a = a_t[k, p] * on[p, k]
            L[k, 0] = a
            if free_sigma:
                L[ne + k, 1] = a / kappa[p]  # d z / d sigma = -z / sigma
        if plat_k:
            L[plat_k, 2] = a_t[plat_k, p] * on[p, plat_k] * M[p]
            if nr and free_sigma:  # d ramp / d sigma = its slope times phi (in the span: its d / d edge)
                L[plat_k, 1] = -a_t[ne, p] * ramp_on[p] * sig_p[p] / (kappa[p] * span)
        s = -1.0 / sig_p[p]
        for n in range(N):
            r = root[p, n] if with_root else 1.0  # d z / d (e, sigma, mu) per sample, relative to the profile's
            for q in range(3):
                v = 0.0
                for k in range(ne):
                    ph = phi[p, k, n] * r
                    v += L[k, q] * ph
                    if free_sigma:
                        v += L[ne + k, q] * z[p, k, n] * ph * r
                F[p, nb + 1 + q, n] = v * s
        for q in range(3):
            for j in range(nb + 4):
                v = 0.0
                for n in range(N):
                    v += F[p, nb + 1 + q, n] * W[p, n] * F[p, j, n]
                C[p, q, j] = v
    return _project_off_levels(G, C)


@njit(cache=True, error_model="numpy")
def _schur_terms(A: np.ndarray, g: np.ndarray, usable: np.ndarray, clipped: np.ndarray, tight: np.ndarray,
                 mk: np.ndarray, n_mk: int, side: np.ndarray, n_sides: int) -> tuple:
    """The Gauss-Newton systems of the profiles (A (P, 3, 3), g (P, 3) in (e, sigma, mu)) with their edges
    eliminated: (the profiles whose edge is determined (P,), the edge's information A_ee and its inverse (P,),
    per marker the blur's Hessian (damped) and gradient, per side the blur-scale cross term, the scale's
    Hessian and gradient). A clipped profile with a free step height says little about the shared blur: it
    joins once its step height is held (``tight``)."""
    P = A.shape[0]
    u = np.zeros(P, np.bool_)
    A_ee = np.zeros(P)
    inv_ee = np.zeros(P)
    hss = np.zeros(n_mk)
    rs = np.zeros(n_mk)
    cross = np.zeros(n_sides)
    mm = np.zeros(n_sides)
    rm = np.zeros(n_sides)
    for p in range(P):
        if not (usable[p] and A[p, 0, 0] > 1e-12):
            continue
        u[p] = True
        A_ee[p] = A[p, 0, 0]
        inv_ee[p] = 1.0 / A[p, 0, 0]
        if clipped[p] and not tight[p] > 0:
            continue
        m, sd, iv = mk[p], side[p], inv_ee[p]
        hss[m] += A[p, 1, 1] - A[p, 0, 1] ** 2 * iv
        rs[m] += g[p, 1] - A[p, 0, 1] * g[p, 0] * iv
        cross[sd] += A[p, 1, 2] - A[p, 0, 1] * A[p, 0, 2] * iv
        mm[sd] += A[p, 2, 2] - A[p, 0, 2] ** 2 * iv
        rm[sd] += g[p, 2] - A[p, 0, 2] * g[p, 0] * iv
    for m in range(n_mk):
        hss[m] = hss[m] * (1.0 + 1e-3) + 1e-12
    return u, A_ee, inv_ee, hss, rs, cross, mm, rm


@njit(cache=True, error_model="numpy", fastmath=_SUMS)
def _sample_profiles(img: np.ndarray, sub: np.ndarray, nrm: np.ndarray, offsets: np.ndarray, saturated: float,
                     with_var: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The image ``img`` (H, W; uint8 or float) read by bilinear interpolation along profiles: profile p's ``group``
    sub-profiles start at ``sub`` (P, group, 2) and run along ``nrm`` (P, 2); at ``offsets`` (P, N) along them
    they are averaged. Returns (grey levels, usable: every sub-profile's sample inside the image and none
    saturated, saturated: a pixel the interpolation weighs at ``saturated`` or above, and with ``with_var`` the
    variance the interpolation adds across the profile, t (1 - t) per axis, less its mean 1/6 (else an empty
    array)), (P, N) each. Outside the image the border pixels are repeated."""
    h, w = img.shape
    flat = img.ravel()
    P, group = sub.shape[0], sub.shape[1]
    N = offsets.shape[1]
    prof = np.zeros((P, N))
    ok = np.ones((P, N), np.bool_)
    sat = np.zeros((P, N), np.bool_)
    dvar = np.zeros((P, N) if with_var else (0, 0))
    right, bottom = w - 1.0, h - 1.0
    for p in range(P):
        nx, ny = nrm[p, 0], nrm[p, 1]
        vx, vy = nx * nx / group, ny * ny / group
        for g in range(group):
            bx, by = sub[p, g, 0], sub[p, g, 1]
            xa, ya = bx + offsets[p, 0] * nx, by + offsets[p, 0] * ny
            xb, yb = bx + offsets[p, N - 1] * nx, by + offsets[p, N - 1] * ny
            # the offsets ascend: a sub-profile whose ends are inside (short of the last row and column) is
            # read without clamping
            inner = 0.0 <= min(xa, xb) and max(xa, xb) < right and 0.0 <= min(ya, yb) and max(ya, yb) < bottom
            for n in range(N):
                o = offsets[p, n]
                x, y = bx + o * nx, by + o * ny
                if inner:
                    ix, iy = int(x), int(y)
                    tx, ty = x - ix, y - iy
                    k = iy * w + ix
                    a, b, c, d = float(flat[k]), float(flat[k + 1]), float(flat[k + w]), float(flat[k + w + 1])
                else:
                    if not (0.0 <= x <= right and 0.0 <= y <= bottom):
                        ok[p, n] = False
                        if not (abs(x) < 1e9 and abs(y) < 1e9):  # not a number, or far out: nothing to read
                            continue
                    fx, fy = math.floor(x), math.floor(y)
                    tx, ty = x - fx, y - fy
                    x0, y0 = min(max(int(fx), 0), w - 1), min(max(int(fy), 0), h - 1) * w
                    x1, y1 = min(max(int(fx) + 1, 0), w - 1), min(max(int(fy) + 1, 0), h - 1) * w
                    a, b = float(flat[y0 + x0]), float(flat[y0 + x1])
                    c, d = float(flat[y1 + x0]), float(flat[y1 + x1])
                top = a + tx * (b - a)
                prof[p, n] += (top + ty * (c + tx * (d - c) - top)) / group
                if max(max(a, b), max(c, d)) >= saturated and (
                        (a >= saturated and tx < 1.0 and ty < 1.0) or (b >= saturated and tx > 0.0 and ty < 1.0)
                        or (c >= saturated and tx < 1.0 and ty > 0.0) or (d >= saturated and tx > 0.0 and ty > 0.0)):
                    sat[p, n] = True
                if with_var:
                    dvar[p, n] += tx * (1.0 - tx) * vx + ty * (1.0 - ty) * vy
    for p in range(P):
        for n in range(N):
            ok[p, n] &= not sat[p, n]
            if with_var:
                dvar[p, n] -= 1.0 / 6.0
    return prof, ok, sat, dvar


@cache
def compile_kernels() -> None:
    """Compile the model's kernels, or load them from numba's cache (0.4-0.8 s, once per process): called
    where a detector that refines with the model is made, so that its first frame is not the slow one."""
    gram = np.ascontiguousarray(np.eye(4)[:, :, None])
    G, _ = _eliminate_levels(gram, 1, 2, np.zeros(1), np.zeros(1))
    _project_off_levels(G, np.zeros((1, 3, 7)))
    S = np.zeros((1, 3))
    on, w, ridge = np.ones((1, 2)), np.ones((1, 3)), np.ones((1, 5))
    for root, plat in ((_NO_ROOT, _NO_PLATFORM), (np.ones((1, 3)), np.ones(1))):
        F, z, phi, gram = _model_gram(S, np.zeros(1), np.zeros((2, 1)), np.ones(1), root, on, np.ones(1), 1, 1,
                                      np.arange(3.0), 2.0, S, w, ridge)
        G, a_t = _eliminate_levels(gram, 2, 3, np.zeros(1), np.zeros(1))
        A, g = _model_step(F, z, phi, root, a_t, on, np.ones(1), 1, 1, np.ones(1), np.ones(1), plat, 2.0, True, w, G)
    one = np.zeros(1, np.intp)
    _schur_terms(A, g, np.ones(1, np.bool_), np.zeros(1, np.bool_), np.zeros(1), one, 1, one, 1)
    _side_lines(np.zeros((3, 2)), np.zeros(3, np.intp), np.ones(3, np.bool_), np.ones(3), 1)
    centroid_edges(np.arange(5.0), np.arange(10.0).reshape(2, 5), np.ones((2, 5), bool), 2.0)
    _place_profiles([np.array([[0.0, 0.0], [20.0, 0.0], [20.0, 20.0], [0.0, 20.0]])], 3.0, 2)
    _windows(np.ones(2), np.ones((2, 3)), np.ones(2))
    for dtype in (np.uint8, np.float32):  # a camera's frame, or an image made float
        _sample_profiles(np.zeros((2, 2), dtype), np.zeros((1, 1, 2)), np.ones((1, 2)), np.zeros((1, 1)), SATURATED,
                         True)
    square = np.array([[[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]]])
    _neighbour_distances(square, one, np.zeros((1, 2)), np.ones((1, 2)), np.ones(2), np.ones((1, 2)))
    _clear_kernel(square, one, one, np.zeros((1, 2)), np.ones((1, 2)), np.zeros(1), np.ones(1), np.ones((1, 1)),
                  np.zeros(1))


def fit_profiles(
    sample: Sampler,
    side: np.ndarray,
    inner_px: np.ndarray | None,
    platform_px: np.ndarray | None,
    edge0: np.ndarray,
    sigma0: float | np.ndarray,
    reach_px: float,
    pos: np.ndarray | None = None,
    n_sides: int = 4,
    iterations: int = ITERS,
    usable: np.ndarray | None = None,
    relocate: Relocate | None = None,
    margin_tolerance: float = 0.0,
    scale: np.ndarray | None = None,
    marker: np.ndarray | None = None,
    relocate_early: float | np.ndarray = 0.0,
) -> ProfileFit:
    """Fit the blurred edge model to P dark-to-bright profiles.

    sample : reads the profiles at given offsets (P, N) along them
    side : (P,) side index of each profile (0..n_sides-1): profiles of a side share the platform's scale
    inner_px : (P, K) distances inside the edge of the edges between the border and the pattern's cell
        rows (1, 2, ... cells in), ascending; None: not modelled
    platform_px : (P,) nominal distance of the platform edge outside it (None: no platform edge)
    edge0, sigma0 : starting edge positions (P,) and blur (one per marker), e.g. from ``centroid_edges``
    reach_px : edges farther than this from 0 are not accepted
    pos : (P, 2) where the profiles are (for the plane of step heights; default: along a line)
    usable : (P,) profiles to use (default all)
    relocate : called once the edges are located roughly, to place the neighbours anew from them (the
        detector's corners, from which they were placed, can be off under blur)
    margin_tolerance : relative uncertainty of platform_px, per side (0: exact; else each side's platform
        scale is fitted, with this as its prior's width)
    scale : (P,) cosine of the angle between each profile and its edge's normal (profiles run across their
        edge obliquely, the blur along them is sigma / scale; default 1)
    marker : (P,) which marker each profile belongs to (each marker has its own blur; default all one)
    relocate_early : per marker, the blur below which the edges are good enough to relocate from after one
        iteration (else after two)

    Per iteration and profile, the Gram matrix of [levels' basis | data] gives, by Gaussian elimination of
    the levels, the residual and the levels; with them, the model's derivatives by the edge position, the
    blur and the platform scale are three columns, whose Gram terms, taken through the same elimination,
    are the Gauss-Newton system with the levels projected out (variable projection). Several markers are
    fitted together (numpy's cost is mostly per call, not per profile).
    """
    side = np.asarray(side, dtype=np.intp)
    e = np.asarray(edge0, dtype=np.float64).copy()
    P = e.size
    mk = np.zeros(P, np.intp) if marker is None else np.asarray(marker, dtype=np.intp)
    n_mk = int(mk.max()) + 1
    usable = np.ones(P, bool) if usable is None else np.asarray(usable, dtype=bool).copy()
    pos = np.column_stack([np.arange(P), np.zeros(P)]).astype(float) if pos is None else np.asarray(pos, float)
    inner = None if inner_px is None else np.asarray(inner_px, dtype=np.float64).reshape(P, -1)
    M = None if platform_px is None else np.asarray(platform_px, dtype=np.float64)
    sigma = np.maximum(np.broadcast_to(np.asarray(sigma0, dtype=np.float64), (n_mk,)), 0.4)
    ramp_mk = None  # the markers whose slope behind the platform edge is fitted (decided on the first samples)
    kappa = np.ones(P) if scale is None else np.asarray(scale, dtype=np.float64)
    mu = np.ones(n_sides)
    fit_mu = M is not None and margin_tolerance > 0
    noise2 = 1.0
    amp = np.zeros(P)
    A_ee = np.zeros(P)
    rms = np.zeros(P)
    clipped = np.zeros(P, bool)
    expect = np.zeros(P)  # step height expected from the other profiles (0: none yet)
    tight = np.zeros(P)  # its prior's weight per unit noise variance
    sampled = np.zeros(n_mk)
    stale = True
    free_sigma = True  # the blur is fitted until it settles, then held (its derivative columns dropped)
    for it in range(iterations):
        if relocate is not None and it in (1, 2) and it == (1 if np.all(sigma < relocate_early) else 2):
            moved = relocate(e, usable, sigma)
            if moved is not None:
                inner = None if moved[0] is None else np.asarray(moved[0], dtype=np.float64).reshape(P, -1)
                M = None if moved[1] is None else np.asarray(moved[1], dtype=np.float64)
                stale = True
        sig_p = sigma[mk] / kappa  # the blur along each profile
        wins = None
        # (re)sample for this blur (on Python floats: a value per marker)
        ratios = zip(sigma.tolist(), sampled.tolist(), strict=True)
        if any(abs(math.log(sg / max(sp, 1e-9))) > 0.3 for sg, sp in ratios):
            wins = _windows(sig_p, inner, None if M is None else M * mu[side])
            offsets = _offsets(sig_p, wins[0], wins[1])
            S = e[:, None] + offsets[None, :]
            Y, valid, sat, dvar = sample(S)
            sampled = sigma.copy()
            stale = True
        if stale:  # which samples and neighbouring edges each profile's model takes in
            lo, hi, edges = wins or _windows(sig_p, inner, None if M is None else M * mu[side])
            rel0 = offsets[None, :]
            inwin = (rel0 >= lo[:, None]) & (rel0 <= hi[:, None])
            V = (valid & inwin).astype(np.float64)
            clipped = (sat & inwin).any(1)
            cols = np.flatnonzero(edges.any(0))  # the neighbouring edges some profile models
            plat_k = int(np.flatnonzero(cols == 0)[0]) + 1 if (cols == 0).any() else 0
            ne = 1 + cols.size
            on = np.ones((P, ne))
            on[:, 1:] = edges[:, cols]
            nl = 2  # the background: constant and slope
            # behind the platform edge the light has a slope of its own (a highlight on the platform ends
            # at its edge; the link behind is lit differently): a ramp from the platform edge
            if ramp_mk is None:  # blurred markers, and those a highlight clips
                lit_mk = np.bincount(mk, clipped, n_mk) > 0
                ramp_mk = (sigma >= RAMP_SIGMA_PX) | lit_mk
                # a prior on the change of slope for the blurred ones (a highlight's is steep): it keeps the
                # ramp from fitting clutter where little of the profile lies behind the platform
                ramp_w = np.where(lit_mk, 0.0, 1.0 / RAMP_TOL**2)
            nr = int(bool(plat_k) and bool(ramp_mk.any()))
            nb = nl + ne + nr
            span = float(offsets[-1] - offsets[0])  # the slopes' scale
            # the data about its mean (the constant absorbs it)
            ydev = Y - (Y * V).sum(1, keepdims=True) / np.maximum(V.sum(1, keepdims=True), 1.0)
            n_valid = V.sum(1)
            ramp_on = on[:, plat_k] * ramp_mk[mk] if nr else np.zeros(P)
            n_par = 1.0 + nl + on.sum(1) + ramp_on  # background, levels and edge position
            dist = np.zeros((ne, P))
            for k, j in enumerate(cols, start=1):
                if j:
                    dist[k] = -inner[:, j - 1]
            stale = False
            W = None
        if W is None:
            W = V * usable[:, None]
            ridge = np.zeros((P, nb))
            ridge[:, nl : nl + ne] = 1.0 - on  # a level a profile does not model is held at 0
            if nr:
                ridge[:, nl + ne] = 1.0 - ramp_on + ramp_on * ramp_w[mk] * noise2 / span**2
            ridge += 1e-9 + (~usable)[:, None]
        if plat_k:
            dist[plat_k] = M * mu[side]
        if dvar is None:
            root = _NO_ROOT
        else:  # each sample's own blur: the interpolation's share differs from sample to sample
            s2 = (sigma * sigma)[mk][:, None]
            root = np.sqrt(s2 / np.maximum(s2 + dvar, 0.05))  # sig_p over the sample's
        # the model's columns and the Gram matrices of [levels' basis | data] (nb + 1, nb + 1, P): the
        # elimination below then runs along the profiles
        Wg = W  # this iteration's weights (the screening below sets W anew for the next one)
        F, z, phi, Gam0 = _model_gram(S, e, dist, sig_p, root, on, ramp_on, plat_k, nr, offsets, span, ydev, Wg,
                                      ridge)
        Gam, a_t = _eliminate_levels(Gam0, nl, ne + nr, tight * noise2, expect)
        a_l = a_t[:ne].T * on
        amp = a_l[:, 0]
        ss = np.maximum(Gam[nb, nb], 0.0) * usable
        rms = np.sqrt(ss / np.maximum(n_valid - n_par, 1.0))
        noise2 = max(float(ss.sum()) / max(float(((n_valid - n_par) * usable).sum()) - n_mk, 1.0), 1e-6)
        if it == 1 and usable.any():
            # screen the profiles: the edge must rise, fit the model, and be sampled on both sides (a clipped
            # profile needs the foot of its edge, and is judged at the end, with the step height of its
            # unclipped neighbours)
            rel = S - e[:, None]
            near = rel >= -2.0 * sig_p[:, None]
            below = ((rel < 0) & near & (V > 0)).sum(1)
            above = ((rel > 0) & (rel <= 2.0 * sig_p[:, None]) & (V > 0)).sum(1)
            # a clipped profile must show the foot of its edge rising above the border's level
            top = np.where(near & (rel <= 0) & (V > 0), Y, -np.inf).max(1)
            foot = (V > 0) & ~near & (rel >= -4.0 * sig_p[:, None])
            rise = top - (Y * foot).sum(1) / np.maximum(foot.sum(1), 1)
            good = (below >= 2) & (above >= 2) & (np.abs(e) <= reach_px + sig_p)
            for m in range(n_mk):
                of = mk == m
                free = of & usable & ~clipped
                ref = free if free.any() else of & usable
                if ref.any():
                    good[of] &= (amp[of] > 0.3 * _median(amp[ref])) & (rms[of] <= 3.0 * _median(rms[ref]) + 1.0)
            a_ref = _median(amp[usable & ~clipped]) if (usable & ~clipped).any() else 0.0
            shows_foot = (below >= 2) & (foot.sum(1) >= 2) & (rise >= 0.1 * a_ref)
            usable &= good | (clipped & shows_foot & (np.abs(e) <= reach_px + sig_p))
            W = None
            if not usable.any():
                break
        if it == 1 and (clipped & usable).any():
            # a clipped profile's step height (its top is cut off) is held at that of its unclipped
            # neighbours: it changes smoothly over the marker, and a highlight adds to black and white alike;
            # without enough unclipped ones on the marker, the clipped ones are not fitted
            expect = np.zeros(P)
            for m in range(n_mk):
                of = mk == m
                if (of & clipped & usable).any():
                    if (of & usable & ~clipped).sum() >= 6:
                        expect[of] = _amplitude_plane(pos[of], amp[of], (usable & ~clipped)[of])
                    else:
                        usable &= ~(of & clipped)
            expect *= clipped & usable
            tight = (expect != 0) / (AMP_TOL_CLIPPED * np.maximum(np.abs(expect), 1.0)) ** 2
            W = None
            if tight.any():  # held from this iteration's step on: the levels again, with the prior
                Gam, a_t = _eliminate_levels(Gam0, nl, ne + nr, tight * noise2, expect)
                a_l = a_t[:ne].T * on
                amp = a_l[:, 0]
                rms = np.sqrt(np.maximum(Gam[nb, nb], 0.0) * usable / np.maximum(n_valid - n_par, 1.0))
        # the model's derivatives by (e, sigma, mu), their Gram terms with [levels | data | themselves] and
        # (the elimination's steps applied to them) their Gram matrix and their products with the data
        # projected off the levels' span: the Gauss-Newton system (P, 3, 3), (P, 3)
        A, g = _model_step(F, z, phi, root, a_t, on, ramp_on, plat_k, nr, kappa, sig_p, _NO_PLATFORM if M is None
                           else M, span, free_sigma, Wg, Gam)
        # Schur complement over the profiles' edges; the shared parameters are each marker's blur (and each
        # side's platform scale)
        u, A_ee, inv_ee, hss, rs, cross, mm, rm = _schur_terms(A, g, usable, clipped, tight, mk, n_mk, side, n_sides)
        dmu = np.zeros(n_sides)
        if fit_mu and plat_k:
            side_mk = np.zeros(n_sides, np.intp)
            side_mk[side] = mk  # each side's marker
            prior = noise2 / margin_tolerance**2
            H = np.zeros((n_mk + n_sides, n_mk + n_sides))
            H[np.arange(n_mk), np.arange(n_mk)] = hss
            H[side_mk, n_mk + np.arange(n_sides)] = H[n_mk + np.arange(n_sides), side_mk] = cross
            H[n_mk + np.arange(n_sides), n_mk + np.arange(n_sides)] = (mm + prior) * (1.0 + 1e-3)
            rm -= prior * (mu - 1.0)
            try:
                dth = np.linalg.solve(H, np.concatenate([rs, rm]))
            except np.linalg.LinAlgError:
                break
            dsig, dmu = dth[:n_mk], np.minimum(np.maximum(dth[n_mk:], -0.2), 0.2)
        else:
            dsig = rs / hss
        # (np.minimum and np.maximum: np.clip costs more per call)
        dsig = np.minimum(np.maximum(dsig, -0.3 * sigma), 0.3 * sigma) * free_sigma
        de = np.minimum(np.maximum((g[:, 0] - A[:, 0, 1] * dsig[mk] - A[:, 0, 2] * dmu[side]) * inv_ee, -sig_p), sig_p)
        e += de * u
        sigma = np.minimum(np.maximum(sigma + dsig, 0.3), 50.0)
        mu = np.minimum(np.maximum(mu + dmu, 0.3), 3.0)
        # converged: the step (taken with the neighbours and profiles as they now are) is small, after the
        # screening (and, with clipped profiles, once their step height is held)
        tol = np.where(clipped, TOL_CLIPPED_PX, TOL_PX)
        settled = np.all(np.abs(de * u) < tol) and np.all(np.abs(dsig) < TOL_SIGMA * sigma)
        if it >= (2 if tight.any() else 1) and settled:
            break
        if free_sigma and it >= 2 and np.all(np.abs(dsig) < 1e-3 * sigma) and not fit_mu:
            free_sigma = False
    judged = usable & clipped
    if judged.any() and (usable & ~clipped).any():
        usable &= ~judged | (rms <= 3.0 * _median(rms[usable & ~clipped]) + 1.0)
    return ProfileFit(e, sigma, mu, amp, rms, np.where(usable, A_ee, 0.0), usable, clipped, math.sqrt(noise2))


def _intersections(lines: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Corner k of each quad at the intersection of its side k - 1 and side k: lines (n, 4, 3) as (a, b, c),
    a x + b y = c -> (corners (n, 4, 2), ok (n,): no two adjacent sides parallel). (On Python floats: numpy
    costs more per call than these few products.)"""
    out = np.zeros((lines.shape[0], 4, 2))
    ok = np.ones(lines.shape[0], bool)
    for m, quad in enumerate(lines.tolist()):
        corners = []
        for k in range(4):
            (a1, b1, c1), (a2, b2, c2) = quad[k - 1], quad[k]
            det = a1 * b2 - a2 * b1
            if abs(det) < 1e-9:
                ok[m] = False
                break
            corners.append(((c1 * b2 - c2 * b1) / det, (a1 * c2 - a2 * c1) / det))
        else:
            out[m] = corners
    return out, ok


def _corner_sigma(lines: np.ndarray, stats: list[tuple[np.ndarray, float, float]],
                  corners: np.ndarray) -> float:
    """RMS 1-sigma corner-coordinate uncertainty propagated from the four lines' (4, 3) offset and angle errors
    (stats: per line, its points' mean (2,) and its offset and angle variances) to the corners (4, 2) (on
    Python floats: numpy costs more per call than these few products)."""
    ln = lines.tolist()
    st = [(float(mean[0]), float(mean[1]), float(var_d), float(var_a)) for mean, var_d, var_a in stats]
    total = 0.0
    for k, (cx, cy) in enumerate(corners.tolist()):
        a, b = (k - 1) % 4, k
        (n00, n01, _), (n10, n11, _) = ln[a], ln[b]
        det = n00 * n11 - n01 * n10
        if abs(det) < 1e-9:
            return float("inf")
        v = []
        for j in (a, b):
            mx, my, var_d, var_a = st[j]
            along = (cx - mx) * -ln[j][1] + (cy - my) * ln[j][0]
            v.append(var_d + along**2 * var_a)
        # corner shift = N^-1 (line shifts): its covariance trace, with N^-1 = adj(N) / det
        total += 0.5 * ((n11**2 + n10**2) * v[0] + (n01**2 + n00**2) * v[1]) / det**2
    return math.sqrt(total / 4)


def _lines_of_sides(points: np.ndarray, side: np.ndarray, ok: np.ndarray, n: int = 4,
                    weights: np.ndarray | None = None) -> np.ndarray | None:
    """Total least squares line (a, b, c) per side (a x + b y = c, a^2 + b^2 = 1) through the ``ok`` points
    of each (weighted by ``weights``), all ``n`` at once; None when a side has fewer than 3 points."""
    w = ok.astype(np.float64) if weights is None else ok * np.asarray(weights, dtype=np.float64)
    return _side_lines(np.ascontiguousarray(points, dtype=np.float64), np.asarray(side, dtype=np.intp),
                       np.asarray(ok, dtype=np.bool_), w, n)


@njit(cache=True, error_model="numpy")
def _side_lines(points: np.ndarray, side: np.ndarray, ok: np.ndarray, w: np.ndarray, n: int) -> np.ndarray | None:
    """``_lines_of_sides`` in compiled loops (the sums run in the points' order, as numpy's bincount does)."""
    count = np.zeros(n, np.intp)
    tot, mx, my = np.zeros(n), np.zeros(n), np.zeros(n)
    for i in range(side.size):
        k = side[i]
        count[k] += ok[i]
        tot[k] += w[i]
        mx[k] += w[i] * points[i, 0]
        my[k] += w[i] * points[i, 1]
    if count.min() < 3:
        return None
    mx /= tot
    my /= tot
    sxx, syy, sxy = np.zeros(n), np.zeros(n), np.zeros(n)
    for i in range(side.size):
        k = side[i]
        dx, dy = points[i, 0] - mx[k], points[i, 1] - my[k]
        sxx[k] += w[i] * dx * dx
        syy[k] += w[i] * dy * dy
        sxy[k] += w[i] * dx * dy
    out = np.empty((n, 3))
    for k in range(n):
        theta = 0.5 * math.atan2(2.0 * sxy[k], sxx[k] - syy[k])  # the line's direction
        a, b = -math.sin(theta), math.cos(theta)
        out[k, 0], out[k, 1], out[k, 2] = a, b, a * mx[k] + b * my[k]
    return out


@njit(cache=True, error_model="numpy")
def _homography(quad: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The homography from the unit square (corners (0,0), (1,0), (1,1), (0,1)) to ``quad`` (4, 2), in
    closed form, and its inverse."""
    x0, y0, x1, y1 = quad[0, 0], quad[0, 1], quad[1, 0], quad[1, 1]
    x2, y2, x3, y3 = quad[2, 0], quad[2, 1], quad[3, 0], quad[3, 1]
    dx1, dx2, dx3 = x1 - x2, x3 - x2, x0 - x1 + x2 - x3
    dy1, dy2, dy3 = y1 - y2, y3 - y2, y0 - y1 + y2 - y3
    den = dx1 * dy2 - dx2 * dy1
    g = (dx3 * dy2 - dx2 * dy3) / den
    h = (dx1 * dy3 - dx3 * dy1) / den
    H = np.array([[x1 - x0 + g * x1, x3 - x0 + h * x3, x0], [y1 - y0 + g * y1, y3 - y0 + h * y3, y0], [g, h, 1.0]])
    a, b, c, d, e, f, p, q, r = H[0, 0], H[0, 1], H[0, 2], H[1, 0], H[1, 1], H[1, 2], H[2, 0], H[2, 1], H[2, 2]
    adj = np.array([[e * r - f * q, c * q - b * r, b * f - c * e], [f * p - d * r, a * r - c * p, c * d - a * f],
                    [d * q - e * p, b * p - a * q, a * e - b * d]])
    return H, adj / (a * adj[0, 0] + b * adj[1, 0] + c * adj[2, 0])


@njit(cache=True, error_model="numpy")
def _neighbour_distances(Q: np.ndarray, mk: np.ndarray, centres: np.ndarray, normals: np.ndarray,
                         deltas: np.ndarray, q_out: np.ndarray) -> np.ndarray:
    """Distances (P, D) along each profile from its centre to the images of the lines ``deltas`` (D,) (in
    marker sides) beyond its side, outwards ``q_out`` (P, 2) in the marker plane, through its marker's
    homography (quads Q (n, 4, 2), the profiles' markers mk (P,))."""
    P, D = centres.shape[0], deltas.size
    Hs = np.empty((Q.shape[0], 2, 3, 3))
    for m in range(Q.shape[0]):
        Hs[m, 0], Hs[m, 1] = _homography(Q[m])
    d = np.empty((P, D))
    for p in range(P):
        H, Hi = Hs[mk[p], 0], Hs[mk[p], 1]
        cx, cy = centres[p, 0], centres[p, 1]
        u, v = _apply_h1(Hi, cx, cy)
        for j in range(D):
            x, y = _apply_h1(H, u + deltas[j] * q_out[p, 0], v + deltas[j] * q_out[p, 1])
            d[p, j] = (x - cx) * normals[p, 0] + (y - cy) * normals[p, 1]
    return d


def _clear_of_corners(quads: np.ndarray, mk: np.ndarray, side: np.ndarray, centres: np.ndarray,
                      normals: np.ndarray, edge: np.ndarray, sigma: np.ndarray, inner_px: np.ndarray,
                      platform_px: np.ndarray | None) -> np.ndarray:
    """Profiles whose window, with 2 sigma to spare, no edge of the two adjacent sides of their marker
    crosses (their outer edge, platform edge or first cell rows). quads (n, 4, 2); mk, side (P,): each
    profile's marker and side (0..3)."""
    f64 = np.float64
    inner = np.ascontiguousarray(inner_px, dtype=f64)
    plat = np.zeros(side.size) if platform_px is None else np.asarray(platform_px, dtype=f64)
    return _clear_kernel(np.ascontiguousarray(quads, dtype=f64), np.asarray(mk, np.intp), np.asarray(side, np.intp),
                         np.ascontiguousarray(centres, dtype=f64), np.ascontiguousarray(normals, dtype=f64),
                         np.asarray(edge, dtype=f64), np.asarray(sigma, dtype=f64), inner, plat)


@njit(cache=True, error_model="numpy")
def _clear_kernel(quads: np.ndarray, mk: np.ndarray, side: np.ndarray, centres: np.ndarray, normals: np.ndarray,
                  edge: np.ndarray, sigma: np.ndarray, inner_px: np.ndarray, platform_px: np.ndarray) -> np.ndarray:
    """``_clear_of_corners`` in compiled loops (``platform_px`` zero where there is no platform edge)."""
    n_mk = quads.shape[0]
    P = side.size
    nu = np.empty((n_mk, 4, 2))  # each side's outward unit normal
    off = np.empty((n_mk, 4))
    for m in range(n_mk):
        cx = (quads[m, 0, 0] + quads[m, 1, 0] + quads[m, 2, 0] + quads[m, 3, 0]) / 4.0
        cy = (quads[m, 0, 1] + quads[m, 1, 1] + quads[m, 2, 1] + quads[m, 3, 1]) / 4.0
        for k in range(4):
            j = (k + 1) % 4
            ux, uy = quads[m, j, 1] - quads[m, k, 1], quads[m, k, 0] - quads[m, j, 0]
            norm = math.sqrt(ux * ux + uy * uy)
            ux, uy = ux / norm, uy / norm
            if (quads[m, k, 0] - cx) * ux + (quads[m, k, 1] - cy) * uy < 0:
                ux, uy = -ux, -uy
            nu[m, k, 0], nu[m, k, 1] = ux, uy
            off[m, k] = ux * quads[m, k, 0] + uy * quads[m, k, 1]
    # per side, the mean distance inside of its third edge (or last) and outside of its platform edge
    g_n = np.zeros(4 * n_mk)
    inner = np.zeros(4 * n_mk)
    plat = np.zeros(4 * n_mk)
    col = min(2, inner_px.shape[1] - 1)
    for i in range(P):
        g = 4 * mk[i] + side[i]
        g_n[g] += 1.0
        inner[g] += inner_px[i, col]
        plat[g] += platform_px[i]
    for g in range(4 * n_mk):
        c = max(g_n[g], 1.0)
        inner[g] /= c
        plat[g] /= c
    ok = np.ones(P, np.bool_)
    for i in range(P):
        m = mk[i]
        w_lo = edge[i] - inner_px[i, 0] - 4.0 * sigma[i]
        w_hi = edge[i] + platform_px[i] + 4.5 * sigma[i]
        for step in (-1, 1):
            q = (side[i] + step) % 4
            cos = nu[m, q, 0] * normals[i, 0] + nu[m, q, 1] * normals[i, 1]
            if abs(cos) < 1e-6:
                cos = 1e-6
            base = off[m, q] - (nu[m, q, 0] * centres[i, 0] + nu[m, q, 1] * centres[i, 1])
            qi, qp = inner[4 * m + q], plat[4 * m + q]
            # crossings of the innermost and the outermost of those edges; the others cross between them, or,
            # where the profile starts between them, everywhere but between them
            s1, s2 = (base - qi) / cos, (base + qp) / cos
            lo, hi = min(s1, s2), max(s1, s2)
            if base - qi < 0 and base + qp > 0:
                ok[i] = ok[i] and lo < w_lo and hi > w_hi
            else:
                ok[i] = ok[i] and (hi < w_lo or lo > w_hi)
    return ok


@dataclass
class _Profiles:
    """Where one marker's profiles run (crop coordinates)."""

    corners: np.ndarray  # (4, 2) initial corners
    length: np.ndarray  # (4,) side lengths
    sub: np.ndarray  # (P, group, 2) sub-profile starts on the initial sides
    centres: np.ndarray  # (P, 2)
    normals: np.ndarray  # (P, 2) outward directions: the image of the marker plane's normal to the side
    kappa: np.ndarray  # (P,) cosine between the profile and the side's image normal
    side: np.ndarray  # (P,)
    n_groups: int


def _place_profiles(quads: list[np.ndarray], search_px: float, group: int) -> list[_Profiles | None]:
    """Profiles across the sides of each marker (quads (4, 2) each), as many on each (at least 3) for all."""
    ok, length, sub, centres, normals, kappa, n_groups = _profile_layout(
        np.ascontiguousarray(np.stack(quads), dtype=np.float64), float(search_px), int(group))
    side_of = np.repeat(np.arange(4), n_groups)
    return [_Profiles(q, length[k], sub[k], centres[k], normals[k], kappa[k], side_of, n_groups) if ok[k] else None
            for k, q in enumerate(quads)]


@njit(cache=True, error_model="numpy")
def _apply_h1(H: np.ndarray, x: float, y: float) -> tuple[float, float]:
    """A point mapped by the homography H."""
    w = H[2, 0] * x + H[2, 1] * y + H[2, 2]
    return (H[0, 0] * x + H[0, 1] * y + H[0, 2]) / w, (H[1, 0] * x + H[1, 1] * y + H[1, 2]) / w


@njit(cache=True, error_model="numpy")
def _profile_layout(Q: np.ndarray, search_px: float, group: int) -> tuple:
    """``_place_profiles`` in compiled loops, for markers Q (n, 4, 2) -> (usable (n,), side lengths (n, 4),
    sub-profile starts (n, P, group, 2), profile centres and directions (n, P, 2), their cosines with the
    sides' image normals (n, P), profiles a side)."""
    n = Q.shape[0]
    side = np.empty((n, 4, 2))
    length = np.empty((n, 4))
    nrm = np.empty((n, 4, 2))  # the sides' outward image normals
    tm = np.empty((n, 4))
    ok = np.empty(n, np.bool_)
    fewest = np.inf
    for k in range(n):
        mx = (Q[k, 0, 0] + Q[k, 1, 0] + Q[k, 2, 0] + Q[k, 3, 0]) / 4.0
        my = (Q[k, 0, 1] + Q[k, 1, 1] + Q[k, 2, 1] + Q[k, 3, 1]) / 4.0
        for c in range(4):
            sx, sy = Q[k, (c + 1) % 4, 0] - Q[k, c, 0], Q[k, (c + 1) % 4, 1] - Q[k, c, 1]
            side[k, c, 0], side[k, c, 1] = sx, sy
            length[k, c] = math.sqrt(sx * sx + sy * sy)
            L = max(length[k, c], 1e-9)
            ux, uy = -(sy / L), sx / L
            if (Q[k, c, 0] + sx / 2 - mx) * ux + (Q[k, c, 1] + sy / 2 - my) * uy < 0:
                ux, uy = -ux, -uy
            nrm[k, c, 0], nrm[k, c, 1] = ux, uy
            tm[k, c] = min(0.3, (search_px + 1.5) / L)
        ok[k] = length[k].min() >= 8
        if ok[k]:
            for c in range(4):
                fewest = min(fewest, math.floor(length[k, c] * (1 - 2 * tm[k, c]) / group))
    n_groups = int(min(max(fewest, 3), 40)) if ok.any() else 3
    m = n_groups * group
    P = 4 * n_groups
    sub = np.empty((n, P, group, 2))
    centres = np.empty((n, P, 2))
    normals = np.empty((n, P, 2))
    kappa = np.empty((n, P))
    for k in range(n):
        H, Hi = _homography(Q[k])
        for c in range(4):
            ox, oy = _SQUARE_OUT[c, 0], _SQUARE_OUT[c, 1]
            for gi in range(n_groups):
                p = c * n_groups + gi
                cx, cy = 0.0, 0.0
                for g in range(group):
                    t = tm[k, c] + (gi * group + g + 0.5) / m * (1 - 2 * tm[k, c])
                    sub[k, p, g, 0] = Q[k, c, 0] + t * side[k, c, 0]
                    sub[k, p, g, 1] = Q[k, c, 1] + t * side[k, c, 1]
                    cx += sub[k, p, g, 0]
                    cy += sub[k, p, g, 1]
                cx, cy = cx / group, cy / group
                centres[k, p, 0], centres[k, p, 1] = cx, cy
                # the profiles run along the image of the marker plane's normal to the side, not along the image
                # normal: then the pattern's cell boundaries and the other sides' edges run beside them, as under
                # no perspective
                u, v = _apply_h1(Hi, cx, cy)
                x, y = _apply_h1(H, u + 0.01 * ox, v + 0.01 * oy)
                dx, dy = x - cx, y - cy
                norm = math.sqrt(dx * dx + dy * dy)
                normals[k, p, 0], normals[k, p, 1] = dx / norm, dy / norm
                kappa[k, p] = abs(normals[k, p, 0] * nrm[k, c, 0] + normals[k, p, 1] * nrm[k, c, 1])
    return ok, length, sub, centres, normals, kappa, n_groups


def refine_markers_model(
    gray: np.ndarray,
    corners_px: list[np.ndarray],
    camera: CameraModel | None,
    layout: MarkerLayout | None = None,
    search_px: float = 3.0,
    origin: tuple[int, int] = (0, 0),
    min_usable: float = 0.4,
) -> list[EdgeRefinement | None]:
    """Refine the four corners of each marker by fitting the blurred edge model to profiles across its
    sides (all the markers in one fit: the cost is mostly numpy's per call).

    gray : grey image (uint8, read as it is; any other type as float32), or a crop of it whose top-left pixel
        is ``origin`` in the full image (reaching about a third of each marker's side beyond it)
    corners_px : per marker, (4, 2) initial corners (distorted pixels of the full image, OpenCV order),
        within ``search_px`` of the truth
    min_usable : share of a side's profiles that must fit the model; fewer make the side weak
    Returns per marker an EdgeRefinement, or None when its edges cannot be found.
    """
    layout = layout or MarkerLayout()
    quads = [np.asarray(c, dtype=np.float64).reshape(4, 2) - origin for c in corners_px]
    sides = [mean_side_px(q) for q in quads]
    # profiles of ``group`` sub-profiles about 1 px apart, averaged: at least 8 of them on each side
    img = np.ascontiguousarray(gray, dtype=np.uint8 if gray.dtype == np.uint8 else np.float32)
    span = min(sides) - 2.0 * (search_px + 1.5) if quads else 0.0
    group = int(min(max(round(float(np.mean(sides)) / GROUP_PX), 1), GROUP_MAX, max(span // 8, 1))) if quads else 1
    placed = _place_profiles(quads, search_px, group) if quads else []

    def sampler(pr: list[_Profiles]) -> Sampler:
        sub = np.concatenate([p.sub for p in pr])
        nrm = np.concatenate([p.normals for p in pr])

        def sample(offsets: np.ndarray, interpolation: bool = True
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]:
            prof, ok, sat, dvar = _sample_profiles(img, sub, nrm, np.ascontiguousarray(offsets, dtype=np.float64),
                                                   SATURATED, interpolation)
            return prof, ok, sat, dvar if interpolation else None

        return sample

    # a first look: the plain edge centroid and a rough blur, in a window the initial corners' error allows
    s0 = np.arange(-(search_px + 2.0), search_px + 2.0 + 1e-9, 0.5)
    live = [i for i, p in enumerate(placed) if p is not None]
    if live:
        pr = [placed[i] for i in live]
        y0, v0, sat0, _ = sampler(pr)(np.broadcast_to(s0, (sum(p.centres.shape[0] for p in pr), s0.size)),
                                      interpolation=False)
        c_edge, c_width, c_ok = centroid_edges(s0, y0, v0, search_px)
        c_clear = ~sat0.any(1)  # a clipped profile's centroid is pulled off the edge
        splits = np.cumsum([p.centres.shape[0] for p in pr])[:-1]
        keep = [i for i, ok in zip(live, np.split(c_ok, splits), strict=True) if ok.sum() >= 8]
        pieces = {i: (e, w, ok, cl) for i, e, w, ok, cl in zip(
            live, np.split(c_edge, splits), np.split(c_width, splits), np.split(c_ok, splits),
            np.split(c_clear, splits), strict=True)}
        live = keep
    if not live:
        return [None] * len(quads)
    pr = [placed[i] for i in live]
    counts = [p.centres.shape[0] for p in pr]
    splits = np.cumsum(counts)[:-1]
    mk = np.repeat(np.arange(len(pr)), counts)
    side_of = np.concatenate([p.side for p in pr]) + 4 * mk
    centres = np.concatenate([p.centres for p in pr])
    normals = np.concatenate([p.normals for p in pr])
    kappa = np.concatenate([p.kappa for p in pr])
    c_edge = np.concatenate([pieces[i][0] for i in live])
    c_ok = np.concatenate([pieces[i][2] for i in live])
    c_clear = np.concatenate([pieces[i][3] for i in live])
    sigma0 = np.array([_median(pieces[i][1][pieces[i][2]] * placed[i].kappa[pieces[i][2]]) for i in live])
    # the edges inside: between the border and the first cell row, between rows, up to the far border
    n_rows = max(int(round(1.0 / layout.border)) - 1, 1)
    deltas = np.array([-k * layout.border for k in range(1, n_rows + 1)]
                      + ([layout.margin] if layout.margin is not None else []))
    q_out = _SQUARE_OUT[side_of % 4]

    def neighbours(quads_now: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray | None]:
        """Distances along the profiles from each marker's edge to the pattern's cell rows inside it and to
        the platform edge outside it, from the image homography of the marker ``quad`` (4, 2)."""
        d = _neighbour_distances(np.ascontiguousarray(np.stack(quads_now), dtype=np.float64), mk, centres, normals,
                                 deltas, q_out)
        return -d[:, :n_rows], (d[:, n_rows] if layout.margin is not None else None)

    located = [p.corners for p in pr]
    placed_now: list[tuple[np.ndarray, np.ndarray | None]] = []

    def locate(edge: np.ndarray, ok: np.ndarray, tol: float = 0.0) -> tuple[np.ndarray, np.ndarray | None] | None:
        """The neighbours placed from the quads through the edges found so far (None: no quad moved more
        than ``tol``)."""
        lines = _lines_of_sides(centres + edge[:, None] * normals, side_of, ok, 4 * len(pr))
        moved = False
        if lines is not None:
            quads_now, found = _intersections(lines.reshape(-1, 4, 3))
            for m in np.flatnonzero(found):
                quad = quads_now[m]
                if np.all(np.isfinite(quad)) and np.abs(quad - pr[m].corners).max() < 3 * search_px:
                    moved |= bool(np.abs(quad - located[m]).max() > tol)
                    located[m] = quad
        if not moved and placed_now:
            return None
        placed_now[:] = [neighbours(located)]
        return placed_now[0]

    def relocate(edge: np.ndarray, ok: np.ndarray, sigma: np.ndarray) -> tuple[np.ndarray, np.ndarray | None] | None:
        # the plain centroid's edges placed them: again from the model's, where they moved
        return locate(edge, ok, RELOCATE_PX)

    inner_px, platform_px = locate(c_edge, c_ok & c_clear)  # type: ignore[misc]
    if not c_clear.all():  # a clipped profile starts on the line through its side's unclipped ones
        q = np.stack(located)[mk]  # (P, 4, 2)
        a = q[np.arange(q.shape[0]), side_of % 4]
        b = q[np.arange(q.shape[0]), (side_of + 1) % 4]
        nu = np.stack([b[:, 1] - a[:, 1], a[:, 0] - b[:, 0]], axis=1)
        along = (normals * nu).sum(1)
        cross = ((a - centres) * nu).sum(1) / np.where(np.abs(along) < 1e-9, 1e-9, along)
        c_edge = np.where(c_clear | (np.abs(cross) > search_px), c_edge, cross)
    fit = fit_profiles(sampler(pr), side_of, inner_px, platform_px, c_edge, sigma0, search_px, centres,
                       n_sides=4 * len(pr), usable=c_ok, relocate=relocate,
                       margin_tolerance=layout.margin_tolerance, scale=kappa, marker=mk,
                       relocate_early=0.36 * min(layout.border, layout.margin or 1.0)
                       * np.array([p.length.mean() for p in pr]))
    inner_px, platform_px = placed_now[0]
    points = centres + fit.edge[:, None] * normals
    # near a corner the other side's edges (its outer edge, platform edge and cell rows) run beside the
    # profile: that only changes the levels while they run along it, but where one crosses the profile within
    # the blur's reach of the modelled window the model fails: leave those profiles out
    ok_all = fit.usable & _clear_of_corners(np.stack(located), mk, side_of % 4, centres, normals, fit.edge,
                                            fit.sigma[mk] / kappa, inner_px, platform_px)
    n_sd = 4 * len(pr)
    count = np.bincount(side_of, ok_all, n_sd)
    weak_sd = count < np.maximum(4, min_usable * np.repeat([p.n_groups for p in pr], 4))
    bare = (count < 3)[side_of]
    ok_all |= bare  # a side with nothing to fit keeps the detector's line
    points[bare] = centres[bare]
    pts = points + origin
    und = camera.undistort_points(pts) if camera is not None else pts
    # line weights: the inverse variance of each edge point (a clipped profile, seen only at the foot of its
    # edge, has less information); a weak side's points count alike
    var = fit.noise**2 / np.maximum(fit.info, 1e-12)
    w = np.where(weak_sd[side_of], 1.0, 1.0 / var)
    lines = _lines_of_sides(und, side_of, ok_all, n_sd, w)
    if lines is None:
        return [None] * len(quads)
    # one robust pass: without the points far from their line
    dist = np.abs((und * lines[side_of, :2]).sum(1) - lines[side_of, 2])
    wn = ok_all * w / np.bincount(side_of, ok_all * w, n_sd)[side_of]
    rms = np.sqrt(np.bincount(side_of, wn * dist**2, n_sd))
    keep = ok_all & (dist < np.maximum(3.0 * rms, 0.05)[side_of])
    keep = np.where((np.bincount(side_of, keep, n_sd) >= 4)[side_of], keep, ok_all)
    lines = _lines_of_sides(und, side_of, keep, n_sd, w)
    if lines is None:
        return [None] * len(quads)
    dist = (und * lines[side_of, :2]).sum(1) - lines[side_of, 2]
    wn = keep * w / np.bincount(side_of, keep * w, n_sd)[side_of]
    rms = np.sqrt(np.bincount(side_of, wn * dist**2, n_sd))
    # each line's offset and angle variances, from the scatter of its points
    cnt = np.bincount(side_of, keep, n_sd).astype(float)
    mean = np.stack([np.bincount(side_of, keep * und[:, 0], n_sd), np.bincount(side_of, keep * und[:, 1], n_sd)], 1)
    mean /= cnt[:, None]
    along = ((und - mean[side_of]) * np.stack([-lines[side_of, 1], lines[side_of, 0]], 1)).sum(1)
    var_pt = rms**2 * cnt / np.maximum(cnt - 2, 1)
    var_d = var_pt / cnt
    var_a = var_pt / np.maximum(np.bincount(side_of, keep * along**2, n_sd), 1e-9)
    lengths = np.concatenate([p.length for p in pr])
    var_d = np.where(weak_sd, np.maximum(var_d, 0.25), var_d)  # no better than the detector's line
    var_a = np.where(weak_sd, np.maximum(var_a, 0.25 / lengths**2), var_a)
    out: list[EdgeRefinement | None] = [None] * len(quads)
    ideals, found = _intersections(lines.reshape(-1, 4, 3))
    good = np.flatnonzero(found & np.isfinite(ideals).all((1, 2)))
    if not good.size:
        return out
    allideal = ideals[good].reshape(-1, 2)
    refined = camera.distort_points(allideal) if camera is not None and np.any(camera.dist) else allideal.copy()
    edge_rms = np.sqrt((rms.reshape(len(pr), 4) ** 2).mean(1))
    for j, m in enumerate(good):
        sl = slice(4 * m, 4 * m + 4)
        stats = [(mean[4 * m + k], var_d[4 * m + k], var_a[4 * m + k]) for k in range(4)]
        blur = math.sqrt(max(float(fit.sigma[m]) ** 2 - SAMPLING_VAR_PX2, 0.0))
        out[live[m]] = EdgeRefinement(refined[4 * j : 4 * j + 4], ideals[m], float(edge_rms[m]), blur,
                                      _corner_sigma(lines[sl], stats, ideals[m]),
                                      tuple(int(k) for k in np.flatnonzero(weak_sd[4 * m : 4 * m + 4])))
    return out


def refine_corners_model(
    gray: np.ndarray,
    corners_px: np.ndarray,
    camera: CameraModel | None,
    layout: MarkerLayout | None = None,
    search_px: float = 3.0,
    origin: tuple[int, int] = (0, 0),
    min_usable: float = 0.4,
) -> EdgeRefinement | None:
    """``refine_markers_model`` for one marker."""
    return refine_markers_model(gray, [corners_px], camera, layout, search_px, origin, min_usable)[0]
