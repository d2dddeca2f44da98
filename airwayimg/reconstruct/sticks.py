"""Stage 2: the stick filter (remove specks, bridge dim gaps in tissue).

Throw short straight sticks on a binary slice; a stick is *accepted* when both of
its end pixels are white, and the output is the union of the pixels of all
accepted sticks.  White specks smaller than a stick vanish (no stick can have
both ends on them) and dim gaps inside bright tissue are bridged (sticks reach
across them).

Two forms share one rasteriser (:func:`rasterize_stick`) and one set of integer
stick offsets (:func:`stick_offsets`):

``'grid'`` (deterministic, the default)
    Every stick whose integer end-to-end offset ``(drow, dcol)`` has a length in
    ``length_px``, at every start pixel.  This is the limit of the Monte-Carlo
    form as the number of sticks grows.
``'montecarlo'`` (the method text, faithful and seeded)
    ``N`` random sticks, each *snapped* to a (start pixel, grid offset) pair, so
    that its output is always a subset of the grid output.

Implementation of the grid form: the slice is bit-packed into 64-bit words with
every row padded by at least ``max(length_px)`` black columns, so a shift by
``(drow, dcol)`` is a single shift of one flat bit string.  For each offset ``o``
the map of accepted starts is ``A_o = M & shift(M, -o)`` (and of accepted ends
``B_o = M & shift(M, +o)``).  The first half of every rasterised stick is
covered from ``A_o`` and the second half from ``B_o``; the half-sticks of all
offsets are put into two prefix trees (half-sticks of neighbouring directions
start with the same pixels), so that each shared pixel of a prefix costs one
shifted OR for all the offsets that share it.  For ``length_px=(25, 30)`` this
is ~2100 shifted ORs instead of the ~11300 of the naive form.  A pure numpy
reference, :func:`airwayimg.testing.grid_stick_filter_reference`, is kept to test it
against.

References
----------
Supplement S1 of the source method text, quoted in ``docs/method.md`` ("Stage 2: stick filter"):
"we randomly threw a huge number (~10^7) of short sticks (25-30 pixel units in
length) on the image. If both ends of the stick hit white pixels [...] every
pixel along the stick was kept as valid pixel."
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from functools import lru_cache

import numba
import numpy as np

from .._interrupt import check_cancelled
from .._validate import as_mask, check_choice, check_positive
from ..errors import ParameterError

__all__ = ["METHODS", "StickParams", "rasterize_stick", "stick_filter", "stick_offsets"]

from .choices import STICK_METHODS as METHODS  # noqa: E402 (valid values of ``method``)

#: Sticks drawn per Monte-Carlo chunk (memory only: the output does not depend on it).
_MC_CHUNK = 1 << 18

#: Longest stick of a length range thinner than 1 px that is searched for integer offsets.
_THIN_RANGE_MAX_PX = 1024

#: Reference slice area for ``n_sticks`` (the method text's 512 x 512 slices).
_REFERENCE_AREA_PX = 512 * 512


# --------------------------------------------------------------------------- parameters


def _check_length_px(func: str, length_px) -> tuple[float, float]:
    """Validate ``length_px`` and return it as a tuple of two floats."""
    try:
        lo, hi = (float(v) for v in length_px)
    except (TypeError, ValueError):
        raise ParameterError(
            f"{func}: length_px must be a pair (min, max) of numbers in px, got {length_px!r}"
        ) from None
    if not (math.isfinite(lo) and math.isfinite(hi)):
        raise ParameterError(f"{func}: length_px must be finite, got {length_px!r}")
    if lo < 2.0:
        raise ParameterError(f"{func}: length_px minimum must be >= 2 px, got {length_px!r}")
    if lo > hi:
        raise ParameterError(f"{func}: length_px must have min <= max, got {length_px!r}")
    # (0, ceil(lo)) is an offset whenever ceil(lo) <= hi; only a thin range needs the search,
    # which is refused at lengths where it would be a large allocation
    if math.ceil(lo) <= hi:
        return lo, hi
    if hi > _THIN_RANGE_MAX_PX:
        raise ParameterError(
            f"{func}: length_px={length_px!r} is a range thinner than 1 px at over "
            f"{_THIN_RANGE_MAX_PX} px; give a wider or shorter range"
        )
    if not _offsets_cached(lo, hi).shape[0]:
        raise ParameterError(
            f"{func}: length_px={length_px!r} contains no integer stick offset "
            "(no (drow, dcol) has a length in that range); widen the range"
        )
    return lo, hi


@dataclass(frozen=True)
class StickParams:
    """Parameters of :func:`stick_filter` (field names equal its keywords).

    Attributes
    ----------
    length_px : tuple of float
        ``(min, max)`` stick length in pixels, end pixel centre to end pixel centre.
    method : {'grid', 'montecarlo'}
        Deterministic grid form (default) or the seeded Monte-Carlo form.
    n_sticks : float
        Monte-Carlo sticks per 512 x 512 pixels (scaled by the slice area).
    border : {'extend', 'black'}
        What lies beyond the slice edge: the edge pixels extended outward (default) or black.
    speck_area_px : float
        White components smaller than this (pixels^2, 8-connected) are removed before
        the sticks are thrown (:func:`~.threshold.remove_specks`): a bright speck within
        a stick length of the wall would otherwise be tied to it by a fan of sticks (a
        bump on the basal surface) or, inside the lumen, fill part of it. The pipeline
        takes it to hold at 0.8 um pixels and scales it with the pixel area: 47 px^2 =
        30 um^2, a speck of radius 3 um (a wall cell cut through its middle is ~60 um^2).
        0 = off (the method text).
    """

    length_px: tuple[float, float] = (25.0, 30.0)
    method: str = "grid"
    n_sticks: float = 1e7
    border: str = "extend"
    speck_area_px: float = 47.0

    def __post_init__(self):
        object.__setattr__(self, "length_px", _check_length_px("StickParams", self.length_px))
        check_choice("StickParams", "method", self.method, METHODS)
        check_positive("StickParams", "n_sticks", self.n_sticks)
        check_choice("StickParams", "border", self.border, BORDERS)
        object.__setattr__(self, "n_sticks", float(self.n_sticks))
        check_positive("StickParams", "speck_area_px", self.speck_area_px, allow_zero=True)

    def scaled(self, factor: float) -> StickParams:
        """These parameters with both stick lengths times ``factor`` (each at least 2 px).

        The one rule for rescaling sticks, used for the pixel size and for a thin lumen.

        Examples
        --------
        >>> StickParams().scaled(0.5).length_px
        (12.5, 15.0)
        """
        check_positive("StickParams.scaled", "factor", factor)
        lo, hi = self.length_px
        return replace(self, length_px=(max(2.0, lo * factor), max(2.0, hi * factor)))


# --------------------------------------------------------------------------- geometry


def rasterize_stick(drow, dcol) -> np.ndarray:
    """Pixels of the stick from ``(0, 0)`` to ``(drow, dcol)``, both ends included.

    A DDA with ``n = max(|drow|, |dcol|)`` steps: pixel ``i`` is
    ``floor(i * (drow, dcol) / n + 1/2)`` (exact integer arithmetic).  Consecutive
    pixels are 8-connected.  The rule is exactly symmetric: the stick from ``p`` to
    ``p + o`` covers the same pixels as the stick from ``p + o`` to ``p``
    (``rasterize_stick(-o)[::-1] + o == rasterize_stick(o)``).

    Parameters
    ----------
    drow, dcol : int
        Integer end offset in pixels (rows, columns).

    Returns
    -------
    (L, 2) ndarray of int64
        ``(drow_i, dcol_i)`` offsets from the start pixel, ``L = n + 1``; the first
        row is ``(0, 0)``, the last ``(drow, dcol)``.

    Raises
    ------
    ParameterError
        If ``drow`` or ``dcol`` is not an integer.

    Examples
    --------
    >>> rasterize_stick(1, 4).tolist()
    [[0, 0], [0, 1], [1, 2], [1, 3], [1, 4]]
    """
    try:
        dr, dc = int(drow), int(dcol)
        ok = dr == drow and dc == dcol
    except (TypeError, ValueError, OverflowError):
        ok = False
    if not ok:
        raise ParameterError(
            f"rasterize_stick: drow, dcol must be integers, got ({drow!r}, {dcol!r})"
        )
    n = max(abs(dr), abs(dc))
    if n == 0:
        return np.zeros((1, 2), dtype=np.int64)
    i = np.arange(n + 1, dtype=np.int64)
    return np.stack([(2 * i * dr + n) // (2 * n), (2 * i * dc + n) // (2 * n)], axis=1)


@lru_cache(maxsize=32)
def _offsets_cached(lo: float, hi: float) -> np.ndarray:
    r = math.floor(hi)
    dr, dc = np.mgrid[0 : r + 1, -r : r + 1]
    dr, dc = dr.ravel(), dc.ravel()
    length = np.hypot(dr, dc)
    keep = (length >= lo) & (length <= hi) & ((dr > 0) | ((dr == 0) & (dc > 0)))
    dr, dc = dr[keep], dc[keep]
    order = np.lexsort((length[keep], np.arctan2(dr, dc)))  # by angle, then length
    out = np.stack([dr[order], dc[order]], axis=1).astype(np.int64)
    out.setflags(write=False)
    return out


def stick_offsets(length_px=(25.0, 30.0)) -> np.ndarray:
    """Integer end offsets of the grid sticks.

    Every ``(drow, dcol)`` with ``min <= hypot(drow, dcol) <= max``, one per
    undirected stick: the half-plane ``drow > 0``, or ``drow == 0`` and
    ``dcol > 0`` (angle ``atan2(drow, dcol)`` in ``[0, pi)``).  Sorted by angle,
    then length.

    Parameters
    ----------
    length_px : (float, float)
        ``(min, max)`` stick length in pixels; ``2 <= min <= max``.

    Returns
    -------
    (K, 2) ndarray of int64
        ``(drow, dcol)`` rows; ``K = 440`` for the default ``(25, 30)``.

    Raises
    ------
    ParameterError
        If ``length_px`` is not a valid range or contains no integer offset.

    Examples
    --------
    >>> stick_offsets((2, 2)).tolist()
    [[0, 2], [2, 0]]
    """
    lo, hi = _check_length_px("stick_offsets", length_px)
    return _offsets_cached(lo, hi).copy()


# --------------------------------------------------------------------------- the grid program


@dataclass(frozen=True)
class _GridProgram:
    """Post-order walk of the two half-stick prefix trees (see module docstring).

    One entry per compressed tree node (a node that ends a half-stick, branches,
    or is a leaf): ``depth`` in the compressed tree, the offsets
    ``term[term_ptr[i]:term_ptr[i+1]]`` whose start (``sign=+1``) or end
    (``sign=-1``) maps it adds (several offsets can share a half-stick), and
    its chain of pixels ``qr/qc[edge_ptr[i]:edge_ptr[i+1]]`` (from the node up to
    its compressed parent, exclusive) each of which receives one shifted OR.
    """

    depth: np.ndarray
    term: np.ndarray
    term_ptr: np.ndarray
    sign: np.ndarray
    edge_ptr: np.ndarray
    qr: np.ndarray
    qc: np.ndarray
    offsets: np.ndarray
    max_depth: int


def _build_tree(paths, terms):
    """Prefix tree of ``paths`` (lists of pixel tuples starting at (0, 0)) -> program rows."""
    children = [{}]
    pixel = [(0, 0)]
    term = [[]]
    parent = [-1]
    for n_done, (path, k) in enumerate(zip(paths, terms, strict=True)):
        if n_done % 256 == 0:
            check_cancelled()  # long sticks: seconds of set-up
        node = 0
        for px in path[1:]:
            nxt = children[node].get(px)
            if nxt is None:
                nxt = len(pixel)
                children[node][px] = nxt
                children.append({})
                pixel.append(px)
                term.append([])
                parent.append(node)
            node = nxt
        term[node].append(k)
    compressed = [v == 0 or term[v] or len(children[v]) != 1 for v in range(len(pixel))]
    rows = []  # (depth, terms, edge pixels) in post-order

    def visit(v, depth):
        # iterative post-order over compressed nodes
        stack = [(v, depth, False)]
        while stack:
            u, d, done = stack.pop()
            if done:
                edge = [pixel[u]]
                w = parent[u]
                while w > 0 and not compressed[w]:
                    edge.append(pixel[w])
                    w = parent[w]
                rows.append((d, term[u], edge))
                continue
            stack.append((u, d, True))
            for c in sorted(children[u].values(), reverse=True):
                # descend to the next compressed node below c
                while not compressed[c]:
                    (c,) = children[c].values()
                stack.append((c, d + 1, False))

    visit(0, 0)
    return rows


@lru_cache(maxsize=16)
def _grid_program(lo: float, hi: float) -> _GridProgram:
    offsets = _offsets_cached(lo, hi)
    fwd, rev = [], []
    for dr, dc in offsets:
        p = rasterize_stick(dr, dc)
        n = p.shape[0] - 1
        h = n // 2
        fwd.append([tuple(x) for x in p[: h + 1].tolist()])  # pixels 0..h from the start
        q = rasterize_stick(-dr, -dc)  # from the end: q[j] = p[n - j] - o
        rev.append([tuple(x) for x in q[: n - h].tolist()])  # pixels n..h+1 from the end
    k = np.arange(offsets.shape[0])
    depth, term, term_ptr, sign, ptr, qr, qc = [], [], [0], [], [0], [], []
    for s, paths in ((1, fwd), (-1, rev)):
        for d, t, edge in _build_tree(paths, k):
            depth.append(d)
            term.extend(t)
            term_ptr.append(len(term))
            sign.append(s)
            qr.extend(px[0] for px in edge)
            qc.extend(px[1] for px in edge)
            ptr.append(len(qr))
    def arr(x):
        return np.asarray(x, dtype=np.int64)
    return _GridProgram(
        depth=arr(depth),
        term=arr(term),
        term_ptr=arr(term_ptr),
        sign=arr(sign),
        edge_ptr=arr(ptr),
        qr=arr(qr),
        qc=arr(qc),
        offsets=offsets,
        max_depth=int(max(depth)),
    )


# --------------------------------------------------------------------------- numba kernels
#
# Bit images are flat uint64 arrays of n + 2 words: word j of the image is element
# j + 1 (guard words 0 and n + 1 stay zero), bit x of the flat image is bit x % 64
# of word x // 64, and pixel (r, c) is bit r * stride + c.  Each buffer carries the
# half-open range [lo, hi) of words that may be nonzero.


@numba.njit(cache=True, nogil=True, inline="always")
def _shift_or(dst, src, lo, hi, s, n):
    """dst |= src shifted by ``s`` bits (bit x -> x + s); return the written range.

    The loops run over array views from index 0 so that numba emits no negative-
    index wrap-around and LLVM vectorises them (10x faster than offset indexing).
    """
    ws = s >> 6
    b = s & 63
    j0 = max(lo + ws, 0)
    if b == 0:
        j1 = min(hi + ws, n)
        d = dst[j0 + 1 : j1 + 1]
        a = src[j0 - ws + 1 : j1 - ws + 1]
        for t in range(d.shape[0]):
            d[t] |= a[t]
    else:
        j1 = min(hi + ws + 1, n)
        bl = np.uint64(b)
        br = np.uint64(64 - b)
        d = dst[j0 + 1 : j1 + 1]
        a = src[j0 - ws + 1 : j1 - ws + 1]
        c = src[j0 - ws : j1 - ws]
        for t in range(d.shape[0]):
            d[t] |= (a[t] << bl) | (c[t] >> br)
    return j0, j1


@numba.njit(cache=True, nogil=True, inline="always")
def _and_shift_or(dst, m, lo, hi, s, n):
    """dst |= m & (m shifted by -s bits): bit x set iff bits x and x + s of m are set.

    ``s`` may be negative.  Returns the written range.
    """
    ws = s >> 6
    b = s & 63
    j0 = max(lo, lo - ws - 1)
    j1 = max(min(hi, hi - ws), j0)
    d = dst[j0 + 1 : j1 + 1]
    x = m[j0 + 1 : j1 + 1]
    y = m[j0 + ws + 1 : j1 + ws + 1]
    if b == 0:
        for t in range(d.shape[0]):
            d[t] |= x[t] & y[t]
    else:
        bl = np.uint64(64 - b)
        br = np.uint64(b)
        z = m[j0 + ws + 2 : j1 + ws + 2]
        for t in range(d.shape[0]):
            d[t] |= x[t] & ((y[t] >> br) | (z[t] << bl))
    return j0, j1


@numba.njit(cache=True, nogil=True, inline="always")
def _or_clear(dst, src, lo, hi):
    """dst |= src; src = 0 on words [lo, hi)."""
    d = dst[lo + 1 : hi + 1]
    a = src[lo + 1 : hi + 1]
    for t in range(d.shape[0]):
        d[t] |= a[t]
        a[t] = 0


@numba.njit(cache=True, nogil=True)
def _grid_kernel(i0, i1, m, n, lo_m, hi_m, stride, depth, term, term_ptr, sign, edge_ptr, qr,
                 qc, off_r, off_c, out, buf, blo, bhi):  # fmt: skip
    """Program nodes ``i0 .. i1 - 1`` (post-order); ``out``, ``buf``, ``blo``, ``bhi`` carry
    the state from one call to the next, so the program can run in interruptible chunks."""
    for i in range(i0, i1):
        d = depth[i]
        cur = buf[d]
        for t in range(term_ptr[i], term_ptr[i + 1]):
            # add the accepted start (sign +1) or end (sign -1) map of offset k
            k = term[t]
            s = sign[i] * (off_r[k] * stride + off_c[k])
            a0, a1 = _and_shift_or(cur, m, lo_m, hi_m, s, n)
            if a1 > a0:
                blo[d] = min(blo[d], a0)
                bhi[d] = max(bhi[d], a1)
        lo = blo[d]
        hi = bhi[d]
        if hi <= lo:
            continue
        for e in range(edge_ptr[i], edge_ptr[i + 1]):
            _shift_or(out, cur, lo, hi, qr[e] * stride + qc[e], n)
        if d > 0:  # hand the coverage map to the parent, clear this level
            _or_clear(buf[d - 1], cur, lo, hi)
            blo[d - 1] = min(blo[d - 1], lo)
            bhi[d - 1] = max(bhi[d - 1], hi)
        else:
            cur[lo + 1 : hi + 1] = 0
        blo[d] = n
        bhi[d] = 0


#: cos and sin of pi * k / _TRIG_N for the Monte-Carlo angles (see _montecarlo_kernel).
_TRIG_N = 2048
_COS_TABLE = np.cos(np.pi * np.arange(_TRIG_N) / _TRIG_N)
_SIN_TABLE = np.sin(np.pi * np.arange(_TRIG_N) / _TRIG_N)


@numba.njit(cache=True, nogil=True)
def _montecarlo_kernel(u, m, out, h, w, pad, lo, hi, cos_tab, sin_tab, table, t0, off_flat,
                       path_flat, path_len):  # fmt: skip
    """Snap the sticks given by uniforms ``u`` (n, 4) and paint the accepted ones.

    ``m`` and ``out`` are flat (h + 2 pad) x (w + 2 pad) uint8 images with a black
    margin of ``pad`` pixels, wide enough for any snapped stick, so a stick with
    an end outside the slice is rejected by the mask test alone.  cos and sin of
    the angle come from a table at pi / 2048 steps and the angle-addition formula
    with Taylor series of the remainder (error < 1e-16, no libm call).
    """
    wp = w + 2 * pad
    ntrig = cos_tab.shape[0]
    step = np.pi / ntrig
    for i in range(u.shape[0]):
        cr = -0.5 + u[i, 0] * h
        cc = -0.5 + u[i, 1] * w
        x = u[i, 2] * ntrig  # angle pi * u in [0, pi)
        kt = int(x)
        f = (x - kt) * step
        f2 = f * f
        cl = 1.0 - f2 * (0.5 - f2 * (1.0 / 24.0 - f2 * (1.0 / 720.0)))
        sl = f * (1.0 - f2 * (1.0 / 6.0 - f2 * (1.0 / 120.0)))
        cos_t = cos_tab[kt] * cl - sin_tab[kt] * sl
        sin_t = sin_tab[kt] * cl + cos_tab[kt] * sl
        length = lo + (hi - lo) * u[i, 3]
        vr = length * sin_t
        vc = length * cos_t
        sr = int(np.floor(cr - 0.5 * vr + 0.5))
        sc = int(np.floor(cc - 0.5 * vc + 0.5))
        orr = int(np.floor(vr + 0.5))
        occ = int(np.floor(vc + 0.5))
        if orr < 0 or (orr == 0 and occ < 0):  # same stick, seen from its other end
            sr += orr
            sc += occ
            orr = -orr
            occ = -occ
        k = table[orr, occ + t0]
        start = (sr + pad) * wp + sc + pad
        if m[start] and m[start + off_flat[k]]:
            for j in range(path_len[k]):
                out[start + path_flat[k, j]] = 1


# --------------------------------------------------------------------------- the stage


def _pack(mask: np.ndarray, pad: int):
    """Bit-pack ``mask`` into guarded flat words, rows padded by >= ``pad`` black columns."""
    h, w = mask.shape
    stride = 64 * ((w + pad + 63) // 64)
    padded = np.zeros((h, stride), dtype=bool)
    padded[:, :w] = mask
    words = np.zeros(h * stride // 64 + 2, dtype=np.uint64)
    words[1:-1] = np.packbits(padded, axis=1, bitorder="little").view("<u8").ravel()
    return words, stride


def _unpack(words: np.ndarray, h: int, w: int, stride: int) -> np.ndarray:
    body = words[1:-1].astype("<u8", copy=False).view(np.uint8).reshape(h, stride // 8)
    return np.unpackbits(body, axis=1, count=w, bitorder="little").view(bool)


def _grid(mask: np.ndarray, lo: float, hi: float) -> np.ndarray:
    h, w = mask.shape
    prog = _grid_program(lo, hi)
    words, stride = _pack(mask, math.floor(hi))
    n = words.shape[0] - 2
    nz = np.flatnonzero(words[1:-1])
    out = np.zeros(n + 2, dtype=np.uint64)
    buf = np.zeros((prog.max_depth + 1, n + 2), dtype=np.uint64)
    blo = np.full(prog.max_depth + 1, n, dtype=np.int64)
    bhi = np.zeros(prog.max_depth + 1, dtype=np.int64)
    off_r, off_c = prog.offsets[:, 0].copy(), prog.offsets[:, 1].copy()
    for i0, i1 in _grid_chunks(prog, n):
        check_cancelled()  # between chunks of ~10 ms, so Ctrl-C is answered at once
        _grid_kernel(
            i0, i1, words, n, int(nz[0]), int(nz[-1]) + 1, stride, prog.depth, prog.term,
            prog.term_ptr, prog.sign, prog.edge_ptr, prog.qr, prog.qc, off_r, off_c, out, buf,
            blo, bhi,
        )  # fmt: skip
    return _unpack(out, h, w, stride)


#: Word operations (64-bit shifted ORs) per call of the grid kernel (~10 ms of work).
_GRID_CHUNK_WORD_OPS = 1 << 25


def _grid_chunks(prog: _GridProgram, n_words: int) -> list:
    """Ranges of program nodes of about :data:`_GRID_CHUNK_WORD_OPS` each (one range for
    the default sticks on a 512 x 512 slice)."""
    cost = np.diff(prog.edge_ptr) + np.diff(prog.term_ptr)
    total = np.cumsum(cost, dtype=np.float64) * max(1, n_words)
    per = float(_GRID_CHUNK_WORD_OPS)
    cuts = np.searchsorted(total, per * np.arange(1, int(total[-1] // per) + 1)) + 1
    bounds = [0, *sorted(set(int(c) for c in cuts if 0 < c < len(cost))), len(cost)]
    return list(zip(bounds[:-1], bounds[1:], strict=True))


@lru_cache(maxsize=16)
def _mc_tables(lo: float, hi: float):
    """Nearest-offset table and rasterised paths for the Monte-Carlo snapping."""
    offsets = _offsets_cached(lo, hi)
    t0 = math.floor(hi) + 1
    rr, cc = np.mgrid[0 : t0 + 1, -t0 : t0 + 1]
    # A rounded offset is within sqrt(2)/2 px of a vector of length in [lo, hi]: only
    # cells in that band are ever looked up; the others get index 0 (never used).
    table = np.zeros(rr.shape, dtype=np.int64)
    band = np.flatnonzero((np.hypot(rr, cc) >= lo - 1.0) & (np.hypot(rr, cc) <= hi + 1.0))
    for part in np.array_split(band, max(1, band.size * offsets.shape[0] // 2**22)):
        r, c = rr.flat[part], cc.flat[part]
        d2 = (r[:, None] - offsets[:, 0]) ** 2 + (c[:, None] - offsets[:, 1]) ** 2
        table.flat[part] = np.argmin(d2, axis=1)  # ties: the first in stick_offsets order
    paths = [rasterize_stick(dr, dc) for dr, dc in offsets]
    lmax = max(p.shape[0] for p in paths)
    path_r = np.zeros((len(paths), lmax), dtype=np.int64)
    path_c = np.zeros((len(paths), lmax), dtype=np.int64)
    path_len = np.zeros(len(paths), dtype=np.int64)
    for k, p in enumerate(paths):
        path_r[k, : p.shape[0]] = p[:, 0]
        path_c[k, : p.shape[0]] = p[:, 1]
        path_len[k] = p.shape[0]
    return table, t0, offsets[:, 0].copy(), offsets[:, 1].copy(), path_r, path_c, path_len


def _montecarlo(mask: np.ndarray, lo: float, hi: float, n_sticks: float, seed) -> np.ndarray:
    h, w = mask.shape
    total = round(n_sticks * h * w / _REFERENCE_AREA_PX)
    rng = np.random.default_rng(seed)
    table, t0, off_r, off_c, path_r, path_c, path_len = _mc_tables(lo, hi)
    # Snapped starts lie within hi/2 + 1 px of the slice, starts moved to the other end
    # within a further t0 px, and ends within t0 px of their start (t0 > hi): every
    # pixel the kernel reads is inside the black margin.
    pad = 3 * t0 + 2
    wp = w + 2 * pad
    m = np.zeros((h + 2 * pad, wp), dtype=np.uint8)
    m[pad : pad + h, pad : pad + w] = mask
    out = np.zeros_like(m)
    off_flat = off_r * wp + off_c
    path_flat = path_r * wp + path_c
    buf = np.empty((_MC_CHUNK, 4), dtype=np.float64)
    done = 0
    while done < total:
        check_cancelled()
        u = buf[: min(_MC_CHUNK, total - done)]
        rng.random(out=u)
        _montecarlo_kernel(
            u, m.ravel(), out.ravel(), h, w, pad, lo, hi, _COS_TABLE, _SIN_TABLE, table, t0,
            off_flat, path_flat, path_len,
        )  # fmt: skip
        done += u.shape[0]
    return out[pad : pad + h, pad : pad + w].view(bool)


BORDERS = ("extend", "black")


def stick_filter(
    mask, *, length_px=(25.0, 30.0), method="grid", n_sticks=1e7, border="extend", seed=None,
    speck_area_px: float = 0.0,
):
    """Keep the union of the sticks whose two end pixels are both white.

    A stick of length in ``length_px`` is accepted when both of its end pixels are
    white; every pixel on an accepted stick becomes white in the output.  White
    specks shorter than the shortest stick vanish; dim gaps inside bright tissue
    that a stick can span are bridged.  With ``border='black'`` pixels outside the
    slice count as black, so a stick with an end outside is rejected and tissue
    that leaves the field of view at a slant is eroded near the edge (a wall that
    stops short of the border lets the lumen leak out); the default
    ``border='extend'`` repeats the edge pixels outward by ``ceil(max length) + 1``
    px (numpy ``mode='edge'``), runs the filter and crops, so tissue cut by the
    border reaches it.  (Mirroring would be wrong: a speck near the edge and its
    mirror image would hold a stick between them.)  The price: a white speck that
    touches the border survives, extended outward into a line.

    Parameters
    ----------
    mask : (M, N) ndarray of bool
        Thresholded slice, white = True.  Integer and float arrays are accepted:
        nonzero is white (NaN is an error).  Not modified.
    length_px : (float, float), optional
        ``(min, max)`` stick length in pixels, between end pixel centres
        (the text: 25-30 px on a 512 x 512 slice); ``2 <= min <= max``.
    method : {'grid', 'montecarlo'}, optional
        ``'grid'`` (default, deterministic): every stick whose integer end offset
        ``(drow, dcol)`` (see :func:`stick_offsets`) has a length in
        ``length_px``, at every start pixel; the limit of ``'montecarlo'`` as the
        number of sticks grows.  ``'montecarlo'``: the method text's random
        sticks: centre uniform over the slice area
        (``[-0.5, M - 0.5) x [-0.5, N - 0.5)`` in pixel coordinates), angle uniform in
        ``[0, pi)``, length uniform in ``length_px``.  Each stick is then
        *snapped* to the grid: start pixel ``round(centre - v / 2)``, integer
        offset ``round(v)`` (round half up, componentwise; ``v`` the end-to-end
        vector); an offset in the opposite half-plane is replaced by its negative
        with the start moved to the other end (the same stick); an offset whose
        length falls outside ``length_px`` after rounding is replaced by the
        nearest grid offset (Euclidean; ties to the first in
        :func:`stick_offsets` order), keeping the start pixel (about 4 % of the
        sticks for the default lengths; so every stick thrown is used, and each
        offset is drawn at 0.46-1.1 times the mean rate).  Both forms then
        rasterise with :func:`rasterize_stick`, so the Monte-Carlo output is
        always a subset of the grid output.
    n_sticks : float, optional
        Monte-Carlo only: sticks per 512 x 512 pixels (default 1e7, the text's
        number); the number thrown is ``round(n_sticks * M * N / 512**2)``.
    border : {'extend', 'black'}, optional
        Beyond the slice edge: the edge pixels repeated outward (default) or black
        (the text's literal rule).  Monte-Carlo throws its sticks over the padded slice at the
        same density.
    seed : None, int or numpy.random.Generator, optional
        Monte-Carlo only: passed to :func:`numpy.random.default_rng`.  The output
        depends only on the seed (sticks are drawn as one stream of 4 uniforms
        each).  Ignored by ``'grid'``.
    speck_area_px : float, optional
        First remove white components smaller than this (pixels^2; default 0 = none;
        see :class:`StickParams`).

    Returns
    -------
    (M, N) ndarray of bool
        The union of the accepted sticks.  An all-black mask gives all False.

    Raises
    ------
    ParameterError
        If ``mask`` is not a non-empty 2-D bool/numeric array or contains NaN,
        ``length_px`` is not a valid range (min < 2, min > max, no integer
        offset inside), ``method`` is unknown, ``n_sticks <= 0`` or (Monte-Carlo)
        ``seed`` is not accepted by :func:`numpy.random.default_rng`.

    Notes
    -----
    Accuracy of the Monte-Carlo form: for the default lengths there are
    K = 440 grid offsets, so 1e7 sticks on 512 x 512 sample each (start pixel,
    offset) pair only 1e7 / (512**2 * 440) ~ 0.09 times on average (other
    counts of the offsets give ~0.06).  Inside tissue
    every output pixel is covered by many accepted pairs, so the Monte-Carlo
    output matches the grid output there, but the grid form also keeps thin
    bridges between background specks 25-30 px apart, each supported by a single
    pair, and Monte-Carlo misses most of them.  On the benchmark slice (a
    synthetic tube wall with dim cells and speckle), IoU(Monte-Carlo, grid) within
    3 px of the true wall is 0.94 at 1e7 sticks and 0.997 at 1e8; over the whole
    slice it is only 0.72 at 1e7 (0.93 at 1e8), because of those bridges.  It
    converges to the grid form as ``n_sticks`` grows.  So on a speckled mask the
    grid form leaves more debris outside the tissue (and can tie a bright speck
    25-30 px from the tissue to it by a fan of sticks); remove single-pixel
    speckle before thresholding (the threshold stage's median filter does).

    Speed (one core, CPU time per 512 x 512 slice, ``benchmarks/bench_sticks.py``):
    grid ~5 ms (the naive one OpenCV dilation per offset: ~64 ms; the numpy
    reference ~250 ms); Monte-Carlo with 1e7 sticks ~0.25-0.3 s, of which ~0.08 s
    is drawing the random numbers.

    References
    ----------
    Supplement S1 of the method text, "sticking method"; ``docs/method.md``,
    "Stage 2: stick filter".

    Examples
    --------
    Two white pixels 27 px apart are joined; a lone speck vanishes:

    >>> import numpy as np
    >>> m = np.zeros((5, 60), dtype=bool)
    >>> m[2, 3] = m[2, 30] = True
    >>> m[2, 50] = True
    >>> out = stick_filter(m)
    >>> int(out.sum()), bool(out[2, 3:31].all()), bool(out[2, 50])
    (28, True, False)
    """
    func = "stick_filter"
    m = as_mask(func, "mask", mask, 2)
    lo, hi = _check_length_px(func, length_px)
    check_choice(func, "method", method, METHODS)
    check_positive(func, "n_sticks", n_sticks)
    check_choice(func, "border", border, BORDERS)
    if method == "montecarlo":
        try:
            seed = np.random.default_rng(seed)
        except (TypeError, ValueError) as exc:
            raise ParameterError(f"{func}: seed={seed!r} is not a valid seed ({exc})") from None
    check_positive(func, "speck_area_px", speck_area_px, allow_zero=True)
    if float(speck_area_px) > 1:
        from .threshold import remove_specks

        m = remove_specks(m, min_area_px=speck_area_px)
    if not m.any():
        return np.zeros(m.shape, dtype=bool)
    pad = 0
    if border == "extend":
        pad = math.ceil(hi) + 1
        m = np.pad(m, pad, mode="edge")
    out = _grid(m, lo, hi) if method == "grid" else _montecarlo(m, lo, hi, float(n_sticks), seed)
    if pad:
        out = out[pad:-pad, pad:-pad]
    return np.ascontiguousarray(out)
