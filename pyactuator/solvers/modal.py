"""Exact time stepping of diagonal (modal) linear systems with piecewise-linear input.

For ``dz/dt = lam * z + x(t)`` with ``x`` linear on [t_n, t_{n+1}], the exact step is

    z_{n+1} = p z_n + h [ (phi1 - phi2) x_n + phi2 x_{n+1} ],   p = exp(lam h),
    phi1 = (e^s - 1) / s,  phi2 = (e^s - 1 - s) / s^2,  s = lam h,

(first-order hold).  It is exact for every stiff or oscillatory mode and any step.

:meth:`ModalSystem.simulate` has two evaluations of the same exact solution:

* **segments** (drives that are linear over many grid points, e.g. a measured square
  wave): the grid is cut at the input's knots (:func:`linear_knots`); the state is stepped
  exactly from knot to knot (the step above, one per segment), and inside a segment every
  mode's closed form ``z(tau) = e^{lam tau} (z_0 - P(0)) + P(tau)`` (``P`` the particular
  solution of the linear input, ``tau`` the time since the segment's start) is evaluated
  for all modes and all samples at once, real arithmetic for real modes.  Equally spaced
  samples are cut into tiles (:class:`_Tiles`) that share one table of ``e^{lam pos h}``:
  ``e^{lam tau} = e^{lam T} e^{lam pos h}`` (T the tile's start), so the samples cost one
  matrix product (tiles x outputs, modes) @ (modes, samples per tile) and exponentials
  only per tile and per table entry.  Modes of equal eigenvalue are merged (exact for a scalar
  input).  Slow modes (``|lam| T`` below SPLIT_MIN over the segment length ``T``, where
  the split would cancel) use the phi-function form instead.
* **recursive** (any other input): the exact step over every grid interval, coefficients
  once per class of equal steps; long runs of equal steps filtered with
  :func:`scipy.signal.lfilter` (imported only then), irregular stretches by a blocked
  recursion over all their steps and a block of modes at once; memory stays bounded.

Error of the segment evaluation against the exact response of the first-order-hold input,
besides rounding in each mode (a few eps of its amplitude, like the recursion): the input
is replaced by its chords between knots, within CHORD_TOL = 1e-14 of max |u|; the split
form cancels at most 1 / SPLIT_MIN (= 100) of a mode's amplitude, i.e. ~2e-14; transients
are dropped once below e^-41.5 < 1e-18 of their amplitude.  Tested against the recursion
and against matrix-exponential stepping: <= 2e-13 of each output's peak.

:func:`diagonalise_cascade` turns a block lower-triangular system whose diagonal blocks
are already diagonal (electrical modes -> optional lag -> mechanical modes) into one
diagonal system, by solving the Sylvester equations elementwise.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["phi_functions", "step_coefficients", "linear_knots", "ModalSystem", "segment_tiles", "uses_segments",
           "diagonalise_cascade", "Block", "cluster_nodes", "cluster_error_factor"]

#: The input replaced by its chords between knots deviates from it by at most this
#: fraction of max |u| (:func:`linear_knots`).
CHORD_TOL = 1e-14
#: ``method="auto"`` evaluates by segments when there are at least this many grid
#: points per linear segment of the input, recursively otherwise.
SEGMENT_MIN_POINTS = 8
#: A transient e^{lam tau} is not evaluated once Re(lam) tau < -TAIL_CUT (e^-41.5 < 1e-18).
TAIL_CUT = 41.5
#: Inside a segment of length T the split form is used when |lam| T >= this, for a
#: constant input (cancellation <= 1 / (|lam| T) of the mode's amplitude) and for a ramp
#: (<= 1 / (|lam| T)^2); slower modes use the phi-function form.
SPLIT_MIN = {"constant": 1e-2, "ramp": 1e-1}
#: Blocks of the segment evaluation keep about this many numbers (modes x samples, or
#: tiles x outputs x modes).
BLOCK_ELEMENTS = 1 << 17
#: Points of a tile may deviate from equal spacing by this many ulps of the largest time
#: (the time grid's own rounding); at most TILE_MAX points per tile (:class:`_Tiles`).
TILE_TOL = 4
TILE_MAX = 2048
#: Tiles are evaluated through the modes' states (fields) for more outputs than modes and
#: than this (the few signals a fit asks for keep one evaluation whatever else is asked).
STATES_MIN_OUTPUTS = 64


def phi_functions(s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """phi1(s) = (e^s - 1)/s and phi2(s) = (e^s - 1 - s)/s^2, accurate for small |s|."""
    s = np.asarray(s, dtype=complex)
    small = np.abs(s) < 1e-3
    if not small.any():   # the same values as below, without the series
        em1 = np.expm1(s)
        return em1 / s, (em1 - s) / (s * s)
    ss = np.where(small, 1.0, s)
    em1 = np.expm1(ss)
    phi1 = np.where(small, 1 + s / 2 + s * s / 6 + s**3 / 24, em1 / ss)
    phi2 = np.where(small, 0.5 + s / 6 + s * s / 24 + s**3 / 120, (em1 - ss) / (ss * ss))
    return phi1, phi2


def step_coefficients(lam: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(p, g0, g1) of the exact first-order-hold step of length ``h`` for eigenvalues ``lam``."""
    s = lam * h
    phi1, phi2 = phi_functions(s)
    return np.exp(s), h * (phi1 - phi2), h * phi2


def linear_knots(t: np.ndarray, u: np.ndarray, tol: float = CHORD_TOL) -> np.ndarray:
    """Grid indices (first and last included) between which every input row is linear.

    ``t`` (n_t) [s], ``u`` (m x n_t).  A grid point is a knot where the slope of any row
    changes by more than ``ds = tol max|u| / (n_t (t_end - t_0))``.  Within a segment the
    slopes then differ from its chord's by at most ``n_t ds``, so the input deviates from
    the chord by at most ``tol * max|u|``: the response to the chords (what the segment
    evaluation computes) is that of the input to this relative accuracy.  Extra knots
    (slopes equal only to rounding, e.g. a ramp through many samples) cost time, not accuracy.
    """
    t = np.asarray(t, dtype=float)
    u = np.atleast_2d(u)
    if t.size < 3:
        return np.arange(t.size)
    if u.shape[0] == 1:
        u = u[0]
    slope = (u[..., 1:] - u[..., :-1]) / (t[1:] - t[:-1])
    ds = tol * max(float(u.max()), -float(u.min())) / (t.size * (t[-1] - t[0]))
    kink = np.abs(slope[..., 1:] - slope[..., :-1]) > ds
    if kink.ndim == 2:
        kink = kink.any(axis=0)
    return np.r_[0, np.flatnonzero(kink) + 1, t.size - 1]


def _allclose(a: np.ndarray, b: np.ndarray, rtol: float, atol: float) -> bool:
    """np.allclose(a, b, rtol, atol) for finite arrays, without its overhead."""
    return bool(np.all(np.abs(a - b) <= atol + rtol * np.abs(b)))


def _re_matmul(A: np.ndarray, Z: np.ndarray) -> np.ndarray:
    """Re(A @ Z) with real BLAS calls only."""
    out = A.real @ Z.real
    if np.iscomplexobj(A) and np.iscomplexobj(Z):
        out -= A.imag @ Z.imag
    return out


def _knot_states(lam: np.ndarray, X: np.ndarray, T: np.ndarray) -> np.ndarray:
    """Modal states at the knots (modes x S+1) from rest, for the modal input ``X``
    (modes x S+1) linear between knots ``T`` [s] apart: the exact first-order-hold step."""
    p, g0, g1 = step_coefficients(lam[None, :], T[:, None])          # segments x modes
    f = g0 * X[:, :-1].T + g1 * X[:, 1:].T
    Z = np.zeros((T.size + 1, lam.size), dtype=f.dtype)
    for s in range(T.size):
        np.multiply(p[s], Z[s], out=Z[s + 1])
        Z[s + 1] += f[s]
    return Z.T


def _phi_form(lam: np.ndarray, z0: np.ndarray, x0: np.ndarray, b: np.ndarray, tau: np.ndarray) -> np.ndarray:
    """z(tau) (modes x n_tau) of dz/dt = lam z + x0 + b tau from z(0) = z0, by phi functions
    (accurate for any lam, also lam ~ 0): z = e^s z0 + tau phi1(s) x0 + tau^2 phi2(s) b, s = lam tau."""
    s = lam[:, None] * tau[None, :]
    phi1, phi2 = phi_functions(s)
    return np.exp(s) * z0[:, None] + tau * (phi1 * x0[:, None] + tau * phi2 * b[:, None])


@dataclass(frozen=True)
class _Tiles:
    """The grid points, segment by segment, cut into tiles of equally spaced points.

    Point ``k`` (grid index k) lies ``tau[k]`` [s] after the start of its segment ``seg[k]``
    (a knot starts the segment after it; the last point ends the last segment); it is point
    ``pos[k]`` of tile ``tile[k]``.  Tile ``i`` starts at point ``first[i]``, ``T[i]`` [s]
    after the start of its segment ``owner[i]``, has ``size[i]`` points, the last ``last[i]``
    [s] after that start.  Inside a tile the points lie ``pos h`` after its first one
    (``offsets[pos]``) to TILE_TOL ulps of the largest time (the grid's own rounding), so
    ``e^{lam tau} = e^{lam T} e^{lam pos h}``: one table of ``e^{lam pos h}`` serves every
    tile (:meth:`_Group.tile_terms`).  Knots, and points where the grid is not uniform, are
    tiles of one point.  ``rank`` numbers the tiles of several points (-1 for the others),
    ``long`` lists them; ``flat[k] = rank L + pos`` for their points (L the table's length);
    ``single`` lists the points of the others.
    """

    seg: np.ndarray
    tau: np.ndarray
    tile: np.ndarray
    pos: np.ndarray
    first: np.ndarray
    size: np.ndarray
    owner: np.ndarray
    T: np.ndarray
    last: np.ndarray
    offsets: np.ndarray
    rank: np.ndarray
    long: np.ndarray
    flat: np.ndarray
    single: np.ndarray

    @classmethod
    def of(cls, t: np.ndarray, knots: np.ndarray) -> "_Tiles":
        """The tiles of the grid ``t`` [s] cut at the grid indices ``knots``: each segment's
        inside in tiles of ~sqrt(points) points, those off the table split into single points."""
        seg = np.repeat(np.arange(knots.size - 1), np.diff(knots))
        seg = np.r_[seg, knots.size - 2]
        tau = t - t[knots[:-1]].take(seg)
        h, length = _tile_step(t)
        inside = np.arange(t.size) - knots[:-1].take(seg) - 1           # place inside the segment
        start = (inside % length == 0) | (inside < 0)
        start[-1] = True
        tile, pos, first = _tile_index(start)
        if length > 1:
            dev = np.abs(tau - tau[first].take(tile) - pos * h)
            bad = np.maximum.reduceat(dev, first) > TILE_TOL * np.spacing(max(abs(float(t[0])), abs(float(t[-1]))))
            if bad.any():
                tile, pos, first = _tile_index(start | bad.take(tile))
        size = np.diff(np.r_[first, t.size])
        T = tau[first]
        several = size > 1
        rank = np.where(several, np.cumsum(several) - 1, -1)
        L, long = int(size.max()), np.flatnonzero(several)
        r = rank.take(tile)
        return cls(seg, tau, tile, pos, first, size, seg[first], T, T + (size - 1) * h,
                   h * np.arange(L), rank, long, r * L + pos, np.flatnonzero(r < 0))


def _tile_index(start: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(tile of each point, its place in the tile, first point of each tile) from the tile starts."""
    first = np.flatnonzero(start)
    tile = np.cumsum(start) - 1
    return tile, np.arange(start.size) - first[tile], first


def _tile_step(t: np.ndarray) -> tuple[float, int]:
    """(spacing h [s], points per tile) of the tiles: h the mean step of the longest run of
    steps within 1e-6 of the typical (median) one, ~sqrt(points) per tile (the table and the
    per-tile factors then cost alike); (0, 1) when no two steps are alike."""
    d = np.diff(t)
    h0 = float(np.median(d[::max(1, d.size // 101)]))
    off = np.flatnonzero(np.abs(d - h0) > 1e-6 * h0)
    edges = np.r_[-1, off, d.size]
    k = int(np.argmax(np.diff(edges)))
    a, b = edges[k] + 1, edges[k + 1]                # steps a .. b-1: points a .. b
    if b - a < 2:
        return 0.0, 1
    return float((t[b] - t[a]) / (b - a)), int(min(TILE_MAX, max(1, np.sqrt(t.size))))


def _expm1_table(lam: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """``expm1(lam r)`` (modes x points) at ``r = offsets = j h`` [s], j = 0 .. L-1.

    Real modes directly; complex ones (complex exponentials cost ~20 real ones) from the
    split ``j = q M + p`` (M ~ sqrt L): ``expm1(a + b) = expm1(a) + expm1(b) + expm1(a)
    expm1(b)`` has no cancellation at small arguments (a few eps of the value), and needs
    only ~2 sqrt(L) exponentials per mode.
    """
    if not np.iscomplexobj(lam) or offsets.size < 16:
        return np.expm1(lam[:, None] * offsets)
    L = offsets.size
    M = int(np.sqrt(L))
    h = offsets[1]
    p = np.expm1(lam[:, None] * offsets[:M])[:, None, :]                          # modes x 1 x M
    q = np.expm1(lam[:, None] * (h * M * np.arange(-(-L // M))))[:, :, None]       # modes x Q x 1
    return (q * p + q + p).reshape(lam.size, -1)[:, :L]


@dataclass(frozen=True)
class _Group:
    """Modes of one kind (real arrays for the real modes) over the segments (columns).

    ``D`` (modes x S) is the transient amplitude ``z_0 - P(0)`` of the fast modes (0 for the
    slow ones); ``start`` and ``steady`` (n_out x S) are the group's output at the segment's
    start, ``Re(Cw z_0)``, and of its particular solution there, ``Re(Cw P(0))``; ``cut`` [s]
    is when its slowest transient is below e^-TAIL_CUT (< 1e-18) of its amplitude.
    """

    lam: np.ndarray
    Cw: np.ndarray
    D: np.ndarray
    start: np.ndarray
    steady: np.ndarray
    cut: float

    def tile_terms(self, tiles: _Tiles) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Re(Cw z) of the fast modes, without the particular solution's slope term, at the
        points of ``tiles`` as ``(const, live, coef, table)``: the value at point ``pos`` of tile
        ``i`` is ``const[:, i]``, plus ``Re(Cw coef[:, j] * table[:, pos])`` if ``live[j] = i``
        (const n_out x tiles; coef modes x live tiles; table modes x points per tile).

        Live tiles start before ``cut``; after it every transient is below e^-TAIL_CUT
        (< 1e-18) of its amplitude and dropped: the value is the steady ``Re(Cw P)``.  In a
        tile that ends before the cut it is ``start + Re(Cw D expm1(lam tau))`` (no
        cancellation at small ``lam tau``: slow modes, early points), otherwise ``steady +
        Re(Cw D e^{lam tau})``.  With ``tau = T + r`` (T the tile's start, r = pos h),
        ``expm1(lam tau) = expm1(lam T) + e^{lam T} expm1(lam r)`` and ``e^{lam tau} = e^{lam T}
        + e^{lam T} expm1(lam r)``: the tile's constant plus ``Re(sum_j Cw_j D_j e^{lam_j T}
        expm1(lam_j r))``.
        """
        const = self.steady.take(tiles.owner, axis=1)
        live = np.flatnonzero(tiles.T < self.cut)
        lamT = self.lam[:, None] * tiles.T[live]
        D = self.D.take(tiles.owner[live], axis=1)
        coef = D * np.exp(lamT)                                          # modes x live tiles
        early = tiles.last[live] < self.cut
        const[:, live] = np.where(early, self.start.take(tiles.owner[live], axis=1)
                                  + _re_matmul(self.Cw, D * np.expm1(lamT)), const[:, live]
                                  + _re_matmul(self.Cw, coef))
        table = _expm1_table(self.lam, tiles.offsets) if live.size else None
        return const, live, coef, table


@dataclass
class _Segments:
    """Closed form of ``dz/dt = lam z + B u`` over the S linear segments of the input.

    Columns are segments: ``Z`` the state at each segment's start (last column: the end),
    ``X`` / ``slope`` the modal input [input units] and its slope [1/s] there.  ``fast`` modes
    of a segment are evaluated by the split form ``z = e^{lam tau} (z_0 - P(0)) + P(tau)``
    (``P`` the particular solution of the linear input, whose output slope is ``beta``,
    n_out x S), in two :class:`_Group` (real modes, then complex ones); the others by
    :func:`_phi_form`.  The real modes must come first (views, not copies, of the readout).
    """

    lam: np.ndarray
    Cw: np.ndarray
    Z: np.ndarray
    X: np.ndarray
    slope: np.ndarray
    fast: np.ndarray
    beta: np.ndarray
    groups: list

    @classmethod
    def build(cls, lam, B, Cw, T, u_knots) -> "_Segments":
        """From eigenvalues ``lam``, input matrix ``B`` (modes x m), weighted readout ``Cw``
        (n_out x modes), segment lengths ``T`` [s] and the input at the knots (m x S+1)."""
        X = B * u_knots if B.shape[1] == 1 else cmatmul(B, u_knots)
        slope = (X[:, 1:] - X[:, :-1]) / T
        Z = _knot_states(lam, X, T)
        ramp = np.any(slope != 0, axis=0)
        fast = np.abs(lam)[:, None] * T >= np.where(ramp, SPLIT_MIN["ramp"], SPLIT_MIN["constant"])
        inv = np.divide(1.0, lam, out=np.zeros_like(lam), where=lam != 0)[:, None]
        P0 = np.where(fast, -(X[:, :-1] + slope * inv) * inv, 0)      # P(0) = -x0/lam - b/lam^2
        Pb = np.where(fast, -slope * inv, 0)                            # dP/dtau = -b/lam
        Z0 = np.where(fast, Z[:, :-1], 0)
        decay = -lam.real
        cut = np.divide(TAIL_CUT, decay, out=np.full(lam.size, np.inf), where=decay > 0)
        n_real = int(np.count_nonzero(lam.imag == 0))       # real modes come first (_MergedModes)
        groups = []
        for g in (slice(0, n_real), slice(n_real, lam.size)):
            if g.start == g.stop:
                continue
            real = g.start == 0 and n_real > 0
            lam_g, Cw_g = (lam[g].real, Cw[:, g].real) if real else (lam[g], Cw[:, g])
            D = Z0[g] - P0[g]
            groups.append(_Group(lam_g, Cw_g, D.real if real else D, _re_matmul(Cw[:, g], Z0[g]),
                                 _re_matmul(Cw[:, g], P0[g]), float(cut[g].max())))
        return cls(lam, Cw, Z, X, slope, fast, _re_matmul(Cw, Pb), groups)

    def fast_part(self, tiles: _Tiles) -> np.ndarray:
        """Re(Cw z) of the fast modes (n_out x n_t) at the grid points: each tile's constant
        (:meth:`_Group.tile_terms`, with the particular solution's slope term ``beta T``)
        plus, in the tiles of several points, the tables' part and ``beta r``.  Those come
        from one product per group over chunks of the tiles (coefficients of about
        BLOCK_ELEMENTS numbers per chunk); the real one also carries the constant and
        ``beta r`` (two more rows of its table: ones and r).
        """
        terms = [group.tile_terms(tiles) for group in self.groups]
        const = self.beta.take(tiles.owner, axis=1) * tiles.T
        for c, *_ in terms:
            const += c
        if not tiles.long.size:
            return const.take(tiles.tile, axis=1)
        n_out, L = self.Cw.shape[0], tiles.offsets.size
        if n_out > max(self.lam.size, STATES_MIN_OUTPUTS):
            return self._fast_by_states(tiles, terms, const)
        real = [k for k, g in enumerate(self.groups) if not np.iscomplexobj(g.lam)]
        chunk = max(1, BLOCK_ELEMENTS // max(1, n_out * (self.lam.size + 2)))
        Y = np.empty((n_out, tiles.tau.size))
        for a in range(0, tiles.long.size, chunk):
            sel = tiles.long[a:a + chunk]
            rows = [const[:, sel], self.beta.take(tiles.owner[sel], axis=1)]
            table = [np.ones(L), tiles.offsets]
            if real:
                _, live, coef, tab = terms[real[0]]
                if live.size < tiles.T.size:                     # (transients dropped: no term)
                    full = np.zeros((coef.shape[0], tiles.T.size))
                    full[:, live] = coef
                    coef = full
                rows.insert(0, self.groups[real[0]].Cw[:, None, :] * coef[:, sel].T[None, :, :])
                table.insert(0, tab)
            C = np.concatenate([r if r.ndim == 3 else r[:, :, None] for r in rows], axis=2)
            table = np.vstack(table)
            out = np.empty((n_out, sel.size, L))
            for o in range(n_out):        # (one product per output: its rounding independent of the others)
                np.matmul(C[o], table, out=out[o])
            for k, (group, (_, live, coef, tab)) in enumerate(zip(self.groups, terms)):
                if real and k == real[0]:
                    continue
                rank = tiles.rank[live]
                j = np.flatnonzero((rank >= a) & (rank < a + sel.size))
                if j.size:
                    Cj = coef[:, j].T
                    for o in range(n_out):
                        out[o, rank[j] - a] += _re_matmul(group.Cw[o] * Cj, tab)
            lo, hi = tiles.first[sel[0]], tiles.first[sel[-1]] + tiles.size[sel[-1]]
            Y[:, lo:hi] = out.reshape(n_out, -1).take(tiles.flat[lo:hi] - a * L, axis=1, mode="clip")
        Y[:, tiles.single] = const.take(tiles.tile[tiles.single], axis=1)
        return Y

    def _fast_by_states(self, tiles: _Tiles, terms: list, const: np.ndarray) -> np.ndarray:
        """:meth:`fast_part` for more outputs than modes (fields): the modes' transients at the
        points of a chunk of tiles (``coef`` times the table, modes x points), then one product
        with the readout per group, as before the tables but without exponentials per point."""
        n_out, L = self.Cw.shape[0], tiles.offsets.size
        chunk = max(1, 8 * BLOCK_ELEMENTS // max(1, (self.lam.size + n_out) * L))
        Y = np.empty((n_out, tiles.tau.size))
        Cws = [(np.ascontiguousarray(g.Cw.real), np.ascontiguousarray(g.Cw.imag) if np.iscomplexobj(g.Cw) else None)
               for g in self.groups]
        for a in range(0, tiles.long.size, chunk):
            sel = tiles.long[a:a + chunk]
            out = const[:, sel][:, :, None] + self.beta.take(tiles.owner[sel], axis=1)[:, :, None] * tiles.offsets
            for (re, im), (_, live, coef, tab) in zip(Cws, terms):
                rank = tiles.rank[live]
                j = np.flatnonzero((rank >= a) & (rank < a + sel.size))
                if j.size:
                    Z = (coef[:, j][:, :, None] * tab[:, None, :]).reshape(coef.shape[0], -1)
                    part = (re @ Z.real if im is None else re @ Z.real - im @ Z.imag).reshape(n_out, j.size, L)
                    if j.size == sel.size:
                        out += part
                    else:
                        out[:, rank[j] - a] += part
            lo, hi = tiles.first[sel[0]], tiles.first[sel[-1]] + tiles.size[sel[-1]]
            Y[:, lo:hi] = out.reshape(n_out, -1).take(tiles.flat[lo:hi] - a * L, axis=1, mode="clip")
        Y[:, tiles.single] = const.take(tiles.tile[tiles.single], axis=1)
        return Y

    def slow_part(self, s: int, tau: np.ndarray) -> np.ndarray:
        """Re(Cw z) (n_out x n) of segment ``s``'s slow modes at ``tau`` [s] after its start."""
        slow = ~self.fast[:, s]
        Z = _phi_form(self.lam[slow], self.Z[slow, s], self.X[slow, s], self.slope[slow, s], tau)
        return _re_matmul(self.Cw[:, slow], Z)


def uses_segments(points: int, knots: np.ndarray) -> bool:
    """Whether ``simulate(method="auto")`` evaluates a grid of ``points`` points with these
    ``knots`` by segments (at least SEGMENT_MIN_POINTS points per segment)."""
    return SEGMENT_MIN_POINTS * (knots.size - 1) <= points


def segment_tiles(t: np.ndarray, knots: np.ndarray) -> _Tiles:
    """The tiles of the segment evaluation on the grid ``t`` [s] cut at ``knots``
    (:class:`_Tiles`): pass them to :meth:`ModalSystem.simulate` for many systems on one grid."""
    return _Tiles.of(np.asarray(t, dtype=float), np.asarray(knots))


def _segment_response(lam, B, Cw, t, u, knots, tiles: _Tiles | None = None) -> np.ndarray:
    """Re(Cw z) on the grid ``t`` (n_out x n_t) of ``dz/dt = lam z + B u`` from rest, the
    input ``u`` (m x n_t) being linear between the grid indices ``knots``.

    Every grid point is evaluated from its segment's start (knots from the knot states), the
    fast modes by tables shared by all segments (:class:`_Tiles`), the slow ones (if any)
    segment by segment in blocks of about BLOCK_ELEMENTS numbers.
    """
    tk = t[knots]
    seg = _Segments.build(lam, B, Cw, np.diff(tk), u[:, knots])
    Y = seg.fast_part(_Tiles.of(t, knots) if tiles is None else tiles)
    block = max(64, BLOCK_ELEMENTS // max(lam.size, 1))
    for s in np.flatnonzero(~seg.fast.all(axis=0) & (np.diff(knots) > 1)):
        for a in range(knots[s] + 1, knots[s + 1], block):
            b = min(a + block, knots[s + 1])
            Y[:, a:b] += seg.slow_part(s, t[a:b] - tk[s])
    Y[:, knots] = _re_matmul(Cw, seg.Z)
    return Y


@dataclass(frozen=True)
class _MergedModes:
    """Kept modes of a :class:`ModalSystem` for the segment evaluation.

    Real modes (relative imaginary part <= 1e-12) get exactly real eigenvalues and inputs,
    as in the recursion, and come first.  For a scalar input, modes of bitwise-equal eigenvalue respond
    alike from rest (``z_j = B_j zeta``, ``dzeta/dt = lam zeta + u``), so they merge exactly
    into one mode of input 1 whose readout is ``sum_j weight_j C_j B_j`` (identical cells
    give N equal electrical eigenvalues).  ``readout(C)`` maps a readout over all modes
    to one over ``lam``.
    """

    lam: np.ndarray
    B: np.ndarray
    keep: np.ndarray      # kept mode of each column of C[:, keep]
    scale: np.ndarray     # factor of each kept column (pair weight, times B_j when merged)
    order: np.ndarray | None   # kept columns sorted by merged mode, or None (no merging)
    starts: np.ndarray | None  # first sorted column of each merged mode

    @classmethod
    def of(cls, system: "ModalSystem") -> "_MergedModes":
        keep, weight = system._pairs()
        lam = system.lam[keep]
        real = np.abs(lam.imag) <= 1e-12 * (np.abs(lam) + 1e-300)
        first = np.argsort(~real, kind="stable")                 # real modes first
        keep, weight, real = keep[first], weight[first], real[first]
        lam, B = system.lam[keep], system.B[keep]
        lam = np.where(real, lam.real, lam)
        B = np.where(real[:, None], B.real, B)
        if B.shape[1] != 1:
            return cls(lam, B, keep, weight.astype(complex), None, None)
        # np.unique sorts complex numbers by real part first: exactly real ones stay first
        # only if they are all left of the complex ones, so merge real and complex apart
        groups = [np.unique(lam[real], return_inverse=True), np.unique(lam[~real], return_inverse=True)]
        lam_u = np.r_[groups[0][0], groups[1][0]]
        if lam_u.size == lam.size:
            return cls(lam, B, keep, weight.astype(complex), None, None)
        inv = np.r_[groups[0][1].ravel(), groups[1][1].ravel() + groups[0][0].size]
        order = np.argsort(inv, kind="stable")
        starts = np.r_[0, np.cumsum(np.bincount(inv))[:-1]]
        return cls(lam_u, np.ones((lam_u.size, 1), dtype=complex), keep, weight * B[:, 0], order, starts)

    def readout(self, C: np.ndarray) -> np.ndarray:
        """Weighted readout (n_out x modes) over ``lam`` for a readout ``C`` over all modes."""
        Cw = C[:, self.keep] * self.scale
        return Cw if self.order is None else np.add.reduceat(Cw[:, self.order], self.starts, axis=1)


@dataclass(frozen=True)
class Block:
    """One diagonal block: eigenvalues, direct input matrix (n x m), couplings from earlier blocks.

    ``couplings[j]`` is the matrix (n x n_j) that feeds block j's modal state into this one.
    """

    lam: np.ndarray
    B: np.ndarray
    couplings: dict


def cmatmul(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """A @ B with real BLAS calls only (complex BLAS is ~20x slower on some CPUs here)."""
    if not np.iscomplexobj(A) and not np.iscomplexobj(B):
        return A @ B
    Ar, Ai = A.real, (A.imag if np.iscomplexobj(A) else None)
    Br, Bi = B.real, (B.imag if np.iscomplexobj(B) else None)
    re = Ar @ Br
    im = np.zeros_like(re)
    if Ai is not None and Bi is not None:
        re -= Ai @ Bi
    if Bi is not None:
        im += Ar @ Bi
    if Ai is not None:
        im += Ai @ Br
    return re + 1j * im


@dataclass
class ModalSystem:
    """``dw/dt = lam w + B u(t)``; block k's coordinates are ``z_k = w_k + Y[k] w_{<k}``.

    ``offsets[k]`` is where block k's modes start in w (and its coordinates in z).
    """

    lam: np.ndarray
    B: np.ndarray
    Y: list
    offsets: list[int]

    def readout(self, block: int, R: np.ndarray) -> np.ndarray:
        """Output matrix over w for a readout ``R`` (rows over block ``block``'s coordinates)."""
        a = self.offsets[block]
        n = R.shape[1]
        out = np.zeros((R.shape[0], self.lam.size), dtype=complex)
        if a:
            out[:, :a] = cmatmul(R, self.Y[block])
        out[:, a:a + n] = R
        return out

    @property
    def T(self) -> np.ndarray:
        """The full transform z = T w (dense; for inspection and tests)."""
        n = self.lam.size
        T = np.zeros((n, n), dtype=complex)
        bounds = self.offsets + [n]
        for k in range(len(self.offsets)):
            a, b = bounds[k], bounds[k + 1]
            T[a:b] = self.readout(k, np.eye(b - a))
        return T

    def _pairs(self) -> tuple[np.ndarray, np.ndarray]:
        """(kept modes, weight): real modes weight 1; of each conjugate pair keep one, weight 2.

        Valid because the system is real: conjugate modes have conjugate inputs and outputs,
        so their two contributions sum to twice the real part of one.
        """
        if getattr(self, "_pair_cache", None) is not None:
            return self._pair_cache
        lam, B = self.lam, self.B
        scale = np.abs(lam) + 1e-300
        real = np.abs(lam.imag) <= 1e-12 * scale
        upper = np.flatnonzero(lam.imag > 1e-12 * scale)
        lower = np.flatnonzero(lam.imag < -1e-12 * scale)
        ok = upper.size == lower.size
        if ok and upper.size:
            d = np.abs(lam[upper][:, None] - np.conj(lam[lower])[None, :])
            match = lower[np.argmin(d, axis=1)]
            ok = (np.unique(match).size == match.size
                  and _allclose(lam[match], np.conj(lam[upper]), rtol=1e-9, atol=0)
                  and _allclose(B[match], np.conj(B[upper]), rtol=1e-7, atol=1e-300 + 1e-12 * np.abs(B).max()))
        if ok:
            real[upper] = True          # kept: the real modes and the upper mode of each pair
            keep = np.flatnonzero(real)
            weight = np.where(lam.imag[keep] > 1e-12 * scale[keep], 2.0, 1.0)
        else:  # no clean pairing: keep every mode
            keep, weight = np.arange(lam.size), np.ones(lam.size)
        self._pair_cache = (keep, weight)
        return self._pair_cache

    def _segment_modes(self) -> "_MergedModes":
        """The kept modes (:meth:`_pairs`) as the segment evaluation uses them (cached)."""
        if getattr(self, "_merged_cache", None) is None:
            self._merged_cache = _MergedModes.of(self)
        return self._merged_cache

    def simulate(self, t: np.ndarray, u: np.ndarray, C: np.ndarray, chunk: int = 96,
                 method: str = "auto", knots: np.ndarray | None = None, tiles: "_Tiles | None" = None) -> np.ndarray:
        """Outputs ``Re(C w(t))`` (n_out x n_t) from rest, for input samples ``u`` (m x n_t).

        ``u`` is linear between the samples (first-order hold); the result is exact for such
        input.  ``t[0]`` is the start; the state there is zero.  ``C`` must be the readout of a
        real output (as :meth:`readout` gives), so that conjugate modes can be paired.
        ``method``: "segments" (closed form per linear segment of the input), "recursive"
        (recursion over every grid step) or "auto" (segments when the input has at least
        SEGMENT_MIN_POINTS grid points per linear segment); see the module docstring.
        ``knots``: :func:`linear_knots` of ``(t, u)`` when already known (one drive, many systems);
        ``tiles``: :func:`segment_tiles` of ``(t, knots)``, likewise.
        """
        t = np.asarray(t, dtype=float)
        u = np.atleast_2d(np.asarray(u, dtype=float))
        if method not in ("auto", "segments", "recursive"):
            raise ValueError(f"method = {method!r}: use 'auto', 'segments' or 'recursive'")
        if t.size < 2 or self.lam.size == 0:
            return np.zeros((C.shape[0], t.size))
        if method != "recursive":
            knots = linear_knots(t, u) if knots is None else knots
            if method == "segments" or uses_segments(t.size, knots):
                modes = self._segment_modes()
                return _segment_response(modes.lam, modes.B, modes.readout(C), t, u, knots, tiles)
        return self._simulate_recursive(t, u, C, chunk)

    def _simulate_recursive(self, t: np.ndarray, u: np.ndarray, C: np.ndarray, chunk: int) -> np.ndarray:
        """:meth:`simulate` by the exact step over every grid interval.

        A grid with dropped samples is first filled (:func:`uniform_fill`).  Step
        coefficients once per class of equal steps (relative 1e-9).  Runs of at least
        LFILTER_MIN_RUN equal steps are filtered per mode with :func:`scipy.signal.lfilter`
        (imported only then); stretches of shorter runs (irregular grids such as ngspice's
        points) go through :func:`_affine_scan` for a block of modes at once.  Blocks keep
        modes x samples near SCAN_ELEMENTS (``chunk`` caps the modes per block).
        """
        filled = uniform_fill(t)
        if filled is not None:      # dropped samples: one run on the full grid, read back
            t_full, idx = filled
            return self._simulate_recursive(t_full, on_filled_grid(t, t_full, u), C, chunk)[:, idx]
        n_t = t.size
        out = np.zeros((C.shape[0], n_t))
        h = np.diff(t)
        key = np.round(h / h.max() * 1e9).astype(np.int64)
        _, first, inv = np.unique(key, return_index=True, return_inverse=True)
        inv = inv.ravel()
        h_class = h[first]
        change = np.flatnonzero(np.diff(inv)) + 1
        pieces = _pieces(np.r_[0, change], np.r_[change, inv.size])
        keep, weight = self._pairs()
        Cw = C[:, keep] * weight[None, :]
        lam_all, B_all = self.lam[keep], self.B[keep]
        is_real = np.abs(lam_all.imag) <= 1e-12 * (np.abs(lam_all) + 1e-300)
        size = max(1, min(chunk, SCAN_ELEMENTS // n_t))
        for group, real in ((np.flatnonzero(is_real), True), (np.flatnonzero(~is_real), False)):
            for a in range(0, group.size, size):
                sel = group[a:a + size]
                lam = lam_all[sel].real.astype(complex) if real else lam_all[sel]
                p, g0, g1 = step_coefficients(lam[:, None], h_class[None, :])
                Bsel = B_all[sel].real if real else B_all[sel]
                if real:
                    p, g0, g1 = p.real, g0.real, g1.real
                if u.shape[0] == 1:     # scalar drive: the input gain folded into the coefficients
                    X = u
                    g0, g1 = g0 * Bsel[:, :1], g1 * Bsel[:, :1]
                else:
                    X = Bsel @ u if real else Bsel.real @ u + 1j * (Bsel.imag @ u)
                Z = np.zeros((sel.size, n_t), dtype=np.result_type(g0, X))
                for rs, re, filtered in pieces:
                    c = inv[rs:re]
                    if filtered:        # one class: a first-order filter per mode
                        _filter_run(Z, X, rs, re, p[:, c[0]], g0[:, c[0]], g1[:, c[0]])
                        continue
                    f = g0[:, c] * X[:, rs:re] + g1[:, c] * X[:, rs + 1:re + 1]
                    f[:, 0] += p[:, c[0]] * Z[:, rs]
                    Z[:, rs + 1:re + 1] = _affine_scan(p[:, c], f)
                out += _re_matmul(Cw[:, sel], Z)
        return out


#: A grid is filled to its uniform superset when that adds at most this fraction of samples.
FILL_MAX_ADDED = 0.5


def uniform_fill(t: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """(uniform grid, indices of ``t`` in it) when ``t`` is a uniform grid with samples
    dropped (every step an integer multiple of the shortest, relative 1e-9), else None.

    The drive is linear between the samples of ``t``, so its value at a dropped instant is
    the linear interpolation: the response on the filled grid, read at ``idx``, is the same
    exact recursion, but as one run of equal steps (one lfilter per mode) instead of
    hundreds of short runs.  None also when filling would add more than FILL_MAX_ADDED of
    the samples, or no sample is missing.
    """
    h = np.diff(t)
    h0 = h.min()
    k = np.rint(h / h0)
    if k.max() < 2 or np.any(np.abs(h - k * h0) > 1e-9 * h0) or k.sum() + 1 > (1 + FILL_MAX_ADDED) * t.size:
        return None
    idx = np.r_[0, np.cumsum(k)].astype(np.int64)
    return np.interp(np.arange(idx[-1] + 1), idx, t), idx


def on_filled_grid(t: np.ndarray, full: np.ndarray, y: np.ndarray) -> np.ndarray:
    """``y`` (samples along the last axis, at ``t``) read linearly at the times ``full`` of
    :func:`uniform_fill`: the first-order hold's values at the dropped instants."""
    rows = np.asarray(y, dtype=float).reshape(-1, t.size)
    return np.stack([np.interp(full, t, r) for r in rows]).reshape(np.shape(y)[:-1] + (full.size,))


#: Runs of at least this many equal steps are filtered with lfilter (recursive evaluation);
#: shorter runs join the scanned stretches.  lfilter costs a call per mode and run, so a grid
#: whose equal-step runs are short (a few per cent of dropped samples: runs of ~20-50) is
#: far cheaper scanned whole (benchmarks/bench_modal_grid.py).
LFILTER_MIN_RUN = 256


def _pieces(starts: np.ndarray, stops: np.ndarray) -> list[tuple[int, int, bool]]:
    """Runs of equal steps ``[starts[k], stops[k])`` as (start, stop, filtered) pieces: a long
    run alone (filtered), consecutive short runs merged into one scanned stretch."""
    pieces: list[tuple[int, int, bool]] = []
    for rs, re in zip(starts.tolist(), stops.tolist()):
        if re - rs >= LFILTER_MIN_RUN:
            pieces.append((rs, re, True))
        elif pieces and not pieces[-1][2]:
            pieces[-1] = (pieces[-1][0], re, False)
        else:
            pieces.append((rs, re, False))
    return pieces


def _filter_run(Z, X, rs, re, p, g0, g1) -> None:
    """Z[:, rs+1 .. re] from Z[:, rs] by lfilter: Z_{n+1} = p Z_n + g0 X_n + g1 X_{n+1}.

    ``X`` has one row per mode, or a single row shared by every mode.
    """
    from scipy.signal import lfilter

    shared = X.shape[0] == 1
    for j in range(p.size):
        x = X[0 if shared else j, rs:re + 1]
        zi = [Z[j, rs] - g1[j] * x[0]]
        Z[j, rs:re + 1] = lfilter([g1[j], g0[j]], [1.0, -p[j]], x, zi=zi)[0]


#: Modes x samples per block of the recursive evaluation (memory: a few arrays of this size).
SCAN_ELEMENTS = 1 << 20


def _affine_scan(p: np.ndarray, f: np.ndarray) -> np.ndarray:
    """All ``z_1 .. z_n`` of ``z_{k+1} = p_k z_k + f_k`` from ``z_0 = 0`` (rows independent).

    Blocked: the n steps are cut into ~sqrt(n) blocks of ~sqrt(n) steps; one pass steps every
    block at once from zero (with the running products of p), a second pass carries the
    block-end states forward, and each block adds ``(prod p) * carry``.  This is the same
    recursion reordered (2 sqrt(n) vector steps instead of n scalar ones); |p| <= 1 for
    stable modes, so nothing grows.
    """
    m, n = f.shape
    L = max(1, int(np.sqrt(n)))
    nb = -(-n // L)
    dtype = np.result_type(p, f)
    P = np.ones((m, nb * L), dtype=dtype)
    F = np.zeros((m, nb * L), dtype=dtype)
    P[:, :n], F[:, :n] = p, f
    # step-major layout (L, m, nb): every step of the first pass is one contiguous slice
    P = np.ascontiguousarray(P.reshape(m, nb, L).transpose(2, 0, 1))
    F = np.ascontiguousarray(F.reshape(m, nb, L).transpose(2, 0, 1))
    for k in range(1, L):
        F[k] += P[k] * F[k - 1]           # states from zero at each block's start
        P[k] *= P[k - 1]                  # running products of p
    c = np.zeros(m, dtype=dtype)
    carry = np.zeros((m, nb), dtype=dtype)
    for b in range(1, nb):
        c = P[-1, :, b - 1] * c + F[-1, :, b - 1]
        carry[:, b] = c
    F += P * carry[None, :, :]
    return F.transpose(1, 2, 0).reshape(m, nb * L)[:, :n]


def cluster_nodes(lower: float, upper: float, count: int) -> tuple[np.ndarray, np.ndarray]:
    """Chebyshev nodes of a rate cluster and the Lagrange basis in the scaled variable.

    For decay rates ``mu`` in [lower, upper] (1/s) returns ``(x, A)``: the ``count`` nodes
    ``x_i = c + h cos((2i + 1) pi / (2 count))`` (c the centre, h the half width) and the
    coefficients ``A`` (count x count) of the Lagrange polynomials in ``s = (mu - c) / h``:
    ``l_i(mu) = sum_k A[k, i] s^k`` (``l_i(x_m) = delta_im``).  Interpolating ``e^{-mu t}``
    at these nodes errs by at most :func:`cluster_error_factor` once integrated over t.
    """
    c, h = 0.5 * (lower + upper), 0.5 * (upper - lower)
    u = np.cos((2 * np.arange(count) + 1) * np.pi / (2 * count))
    return c + h * u, np.linalg.inv(np.vander(u, count, increasing=True))


def cluster_error_factor(lower: float, upper: float, count: int) -> float:
    """Bound [s] of ``int_0^inf |e^{-mu t} - sum_i l_i(mu) e^{-x_i t}| dt`` for every mu in
    [lower, upper] (:func:`cluster_nodes`, ``lower > 0``).

    Chebyshev interpolation of ``f(mu) = e^{-mu t}`` at ``count`` nodes errs by at most
    ``max |f^(count)| / count! * 2 (h / 2)^count = 2 t^count e^{-lower t} (h / 2)^count / count!``
    (h the half width); integrated over t >= 0 this is ``2 (h / 2)^count / lower^(count + 1)``.
    """
    h = 0.5 * (upper - lower)
    return 2.0 * (0.5 * h) ** count / lower ** (count + 1)


def diagonalise_cascade(blocks: list[Block], min_gap: float = 1e-9) -> ModalSystem:
    """Diagonalise a cascade of diagonal blocks (block k fed by blocks j < k).

    With w the modes found so far (z_prev = T w) and block k driven by G_k z_prev, the new
    modes are w_k = z_k - Y w with Y_ij = (G_k T)_ij / (lam_w_j - lam_k_i); w_k then obeys
    dw_k/dt = lam_k w_k + (B_k - Y B_w) u.  Eigenvalue pairs closer than ``min_gap``
    (relative) across blocks would make Y singular; they are separated by a relative
    perturbation of that size, which changes the response by the same relative amount.
    """
    lam_w = np.zeros(0, dtype=complex)
    B_w = None
    Ys: list[np.ndarray] = []
    offsets: list[int] = []
    sizes: list[int] = []
    for blk in blocks:
        lam_k = np.asarray(blk.lam, dtype=complex).copy()
        B_k = np.asarray(blk.B, dtype=complex)
        n_k = lam_k.size
        off = lam_w.size
        offsets.append(off)
        sizes.append(n_k)
        if B_w is None:
            B_w, lam_w = B_k, lam_k
            Ys.append(np.zeros((n_k, 0), dtype=complex))
            continue
        GT = np.zeros((n_k, off), dtype=complex)      # G_k T: drive of block k over the modes so far
        for j, Gkj in blk.couplings.items():
            oj = offsets[j]
            if oj:
                GT[:, :oj] += cmatmul(Gkj, Ys[j])
            GT[:, oj:oj + sizes[j]] += Gkj
        diff = lam_w[None, :] - lam_k[:, None]
        scale = np.maximum(np.abs(lam_w[None, :]), np.abs(lam_k[:, None])) + 1e-300
        close = np.abs(diff) < min_gap * scale
        if np.any(close):
            i_idx = np.unique(np.nonzero(close)[0])
            lam_k[i_idx] *= 1 + 10 * min_gap
            diff = lam_w[None, :] - lam_k[:, None]
        Y = GT / diff
        Ys.append(Y)
        B_w = np.vstack([B_w, B_k - cmatmul(Y, B_w)])
        lam_w = np.r_[lam_w, lam_k]
    return ModalSystem(lam_w, B_w, Ys, offsets)
