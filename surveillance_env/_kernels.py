"""Compiled inner loops of the swarm step.

Everything that runs once per drone per step lives here, compiled with numba:
the kinematics, the camera, the relative features and the per-drone reward
lookups. The map-dependent reward terms are precomputed at cell updates (see
:mod:`surveillance_env.rewards`), so a step costs O(N * pixels + N^2).

To keep the cost of a call low, the swarm's state is one (N, 4) array
(x, y, heading, bank) and the constants are one float vector laid out as the
``C_*`` indices below.
"""

from __future__ import annotations

import math
import os

import numba
import numpy as np
from numba import njit, prange

# numba's OpenMP threading layer runs on the OpenMP runtime that torch has loaded, and starting it
# sets that runtime's thread count to numba's (every core): from the first threaded kernel on, torch
# then ran its ops on two threads however it had been set, spinning against any other process (a
# training run beside another one went 5-15x slower, measured). The workqueue layer keeps threads of
# its own. A layer chosen in NUMBA_THREADING_LAYER is kept.
if "NUMBA_THREADING_LAYER" not in os.environ:
    numba.config.THREADING_LAYER = "workqueue"

TWO_PI = 2.0 * math.pi

# layout of the constants vector
C_BANK_STEP = 0
C_MAX_BANK = 1
C_TURN_COEF = 2  # g dt / v
C_STEP_LEN = 3  # v dt
C_WORLD_SIZE = 4
C_CELL_SIZE = 5
C_CLAMP = 6
C_FEATURE_RANGE = 7
C_LAMBDA = 8  # 8..11: lambda1..lambda4
C_DIST_SCALE = 12
C_DISK_AREA = 13
C_PROX_SCALE = 14
C_DIAGONAL = 15  # the map's diagonal (m): r1's distance when no cell is active
N_CONSTS = 16

_FAR = 1 << 40  # squared distance standing for "no active cell on this column"
_FAR_F = float(_FAR)


@njit(cache=True)
def advance(state, actions, consts):
    """Apply one decision step to every drone of ``state`` (N, 4) in place.

    Returns -1 when every action was valid, else the index of the first drone
    whose action is not 0 or 1 (and then nothing is changed).
    """
    n = state.shape[0]
    for i in range(n):
        a = actions[i]
        if a != 0 and a != 1:
            return i
    bank_step = consts[C_BANK_STEP]
    max_bank = consts[C_MAX_BANK]
    turn_coef = consts[C_TURN_COEF]
    step_len = consts[C_STEP_LEN]
    size = consts[C_WORLD_SIZE]
    for i in range(n):
        b = state[i, 3] + (bank_step if actions[i] == 0 else -bank_step)
        if b > max_bank:
            b = max_bank
        elif b < -max_bank:
            b = -max_bank
        state[i, 3] = b
        h = (state[i, 2] + turn_coef * math.tan(b)) % TWO_PI
        state[i, 2] = h
        x = state[i, 0] + step_len * math.cos(h)
        y = state[i, 1] + step_len * math.sin(h)
        state[i, 0] = min(max(x, 0.0), size)
        state[i, 1] = min(max(y, 0.0), size)
    return -1


@njit(cache=True)
def _wrap_unit(x):
    # maps an angle in turns to (-0.5, 0.5]
    return x - math.ceil(x - 0.5)


@njit(cache=True)
def _camera(
    state, i, inv_cell, clamp, flat_active, n_rows, n_cols, ranges, azimuths, cos_buf, sin_buf, idx_buf, image_out
):
    """Image of drone ``i``: one read of the map per (ring, azimuth) sample.

    Two passes: the cell index of every sample (a loop that vectorises), then
    the reads. One fused loop gets vectorised with gather instructions, which
    measured slower than plain reads here (Intel's Gather Data Sampling
    microcode slows gathers down on many x86 CPUs). The indices, hence the
    image, are those of ``floor(position / cell)`` computed sample by sample.
    """
    n_az = azimuths.shape[1]
    hi = state[i, 2]
    ch = math.cos(hi)
    sh = math.sin(hi)
    gx = state[i, 0] * inv_cell
    gy = state[i, 1] * inv_cell
    for j in range(n_az):
        ca = azimuths[0, j]
        sa = azimuths[1, j]
        cos_buf[j] = (ch * ca - sh * sa) * inv_cell
        sin_buf[j] = (sh * ca + ch * sa) * inv_cell
    x_max = float(n_cols)
    y_max = float(n_rows)
    x_last = float(n_cols - 1)
    y_last = float(n_rows - 1)
    stride = np.uint32(n_cols)
    off_map = np.uint32(n_rows * n_cols)  # the index of a sample that reads 0
    # Clipping to [0, n - 1] before truncating gives floor() on the map and the nearest
    # edge cell off it. One loop per mode: a test inside the loop would stop it vectorising.
    p = 0
    if clamp:
        for k in range(ranges.shape[0]):
            r = ranges[k]
            for j in range(n_az):
                fx = gx + r * cos_buf[j]
                fy = gy + r * sin_buf[j]
                cell = np.uint32(min(max(fy, 0.0), y_last)) * stride + np.uint32(min(max(fx, 0.0), x_last))
                idx_buf[p + j] = cell
            p += n_az
    else:
        for k in range(ranges.shape[0]):
            r = ranges[k]
            for j in range(n_az):
                fx = gx + r * cos_buf[j]
                fy = gy + r * sin_buf[j]
                cell = np.uint32(min(max(fy, 0.0), y_last)) * stride + np.uint32(min(max(fx, 0.0), x_last))
                inside = (fx >= 0.0) & (fx < x_max) & (fy >= 0.0) & (fy < y_max)
                idx_buf[p + j] = cell if inside else off_map
            p += n_az
    out = image_out[i, 0].ravel()
    if clamp:
        for q in range(idx_buf.shape[0]):
            out[q] = flat_active[idx_buf[q]]
    else:
        for q in range(idx_buf.shape[0]):
            c = idx_buf[q]
            out[q] = flat_active[c] if c < off_map else 0


@njit(cache=True)
def _pair_row(state, i, feature_range, bank, feat_out, e_out, prox_scale):
    """Drone ``i``'s pairs with every drone m > i (see :func:`observe`).

    Writes both drones' features of each other and the pair's proximity term
    ``exp(-rho / scale)`` into ``e_out[i, m]`` and ``e_out[m, i]``.
    """
    n = state.shape[0]
    px = state[i, 0]
    py = state[i, 1]
    hi = state[i, 2]
    row_i = feat_out[i]
    col_i = 1 + 4 * i  # drone i's block in the rows of drones m > i
    for m in range(i + 1, n):
        qx = state[m, 0]
        qy = state[m, 1]
        hm = state[m, 2]
        dx = qx - px
        dy = qy - py
        rho = math.sqrt(dx * dx + dy * dy)
        f_rho = rho / feature_range
        b_im = _wrap_unit((math.atan2(dy, dx) - hi) / TWO_PI)
        b_mi = _wrap_unit((math.atan2(-dy, -dx) - hm) / TWO_PI)
        col_m = 4 * m - 3  # drone m's block in row i
        row_i[col_m] = f_rho
        row_i[col_m + 1] = b_im
        row_i[col_m + 2] = b_mi
        row_i[col_m + 3] = bank[m]
        row_m = feat_out[m]
        row_m[col_i] = f_rho
        if dy == 0.0:
            # -dy is -0.0 where py - qy is +0.0, and atan2 tells them apart
            row_m[col_i + 1] = _wrap_unit((math.atan2(py - qy, px - qx) - hm) / TWO_PI)
            row_m[col_i + 2] = _wrap_unit((math.atan2(-(py - qy), -(px - qx)) - hi) / TWO_PI)
        else:
            row_m[col_i + 1] = b_mi
            row_m[col_i + 2] = b_im
        row_m[col_i + 3] = bank[i]
        e = math.exp(-rho / prox_scale)
        e_out[i, m] = e
        e_out[m, i] = e


@njit(cache=True)
def _map_terms(state, i, consts, bank, maps, terms_out):
    """Drone ``i``'s reward terms r1, r2 and r3: those read from the maps and its own bank."""
    n_rows = maps.shape[1]
    n_cols = maps.shape[2]
    inv_cell = 1.0 / consts[C_CELL_SIZE]
    cx = min(max(int(math.floor(state[i, 0] * inv_cell)), 0), n_cols - 1)
    cy = min(max(int(math.floor(state[i, 1] * inv_cell)), 0), n_rows - 1)
    # r1: the squared distance to the nearest active cell is the least, over the columns
    # c of the drone's row, of (c - cx)^2 plus the squared distance along column c
    # (integers, exact in floats): the whole-map transform's value at the drone's cell
    column_sq = maps[0, cy]
    g = _FAR_F
    for c in range(n_cols):
        dc = float(c - cx)
        v = dc * dc + column_sq[c]
        if v < g:
            g = v
    d = consts[C_DIAGONAL] if g >= _FAR_F else math.sqrt(g) * consts[C_CELL_SIZE]
    nb = bank[i]
    terms_out[i, 0] = -consts[C_LAMBDA] * d / consts[C_DIST_SCALE]
    terms_out[i, 1] = -consts[C_LAMBDA + 1] * maps[1, cy, cx] / consts[C_DISK_AREA]
    terms_out[i, 2] = -consts[C_LAMBDA + 2] * nb * nb


@njit(cache=True)
def _proximity_and_sum(i, consts, e, terms_out, sums_out):
    """Drone ``i``'s proximity term r4 (from the pair terms ``e``) and its reward, the sum of the four."""
    n = e.shape[0]
    prox = 0.0
    for m in range(n):  # in partner order
        if m != i:
            prox += e[i, m]
    terms_out[i, 3] = -consts[C_LAMBDA + 3] * prox
    # the drone's own reward, summed as numpy's add.reduce(terms, axis=1) sums a row of 4
    # (from 0.0, in order): the same float, signed zeros included
    acc = 0.0
    for k in range(4):
        acc += terms_out[i, k]
    sums_out[i] = acc


@njit(cache=True)
def _drone(state, i, consts, active, ranges, azimuths, bank, buffers, idx_buf, image_out, feat_out, e):
    """Drone ``i``'s image and its pair row; ``buffers`` (2, A) and ``idx_buf`` are its scratch."""
    _camera(
        state,
        i,
        1.0 / consts[C_CELL_SIZE],
        consts[C_CLAMP] != 0.0,
        active.ravel(),
        active.shape[0],
        active.shape[1],
        ranges,
        azimuths,
        buffers[0],
        buffers[1],
        idx_buf,
        image_out,
    )
    _pair_row(state, i, consts[C_FEATURE_RANGE], bank, feat_out, e, consts[C_PROX_SCALE])


@njit(cache=True)
def observe(state, consts, active, ranges, azimuths, maps, image_out, feat_out, terms_out, sums_out):
    """Camera images, relative features, the four reward terms and their sum for every drone.

    ``azimuths`` is (2, A): cos and sin of the image columns' angles from the
    heading; ``maps`` is (2, H, W): the squared distance (in cells) to the
    nearest active cell of the same column (see :func:`column_sq_distance`) and
    the inactive-cell count within r0.

    Each unordered pair of drones is visited once: range and proximity are
    symmetric, and drone i's "bearing of self from j" is drone j's "bearing of
    i" (``-(y_m - y_i)`` and ``y_i - y_m`` are the same float, except for the
    sign of a zero, which ``atan2`` sees: that rare case is computed apart), so
    a pair costs two ``atan2``, one ``sqrt`` and one ``exp``. Each drone's
    proximity sum adds its partners' terms in partner order, as a loop over its
    partners would: the values are bit for bit those of that plain loop.
    """
    n = state.shape[0]
    bank = _banks(state, consts, feat_out)
    e = np.zeros((n, n))
    buffers = np.empty((2, azimuths.shape[1]))
    idx_buf = np.empty(azimuths.shape[1] * ranges.shape[0], dtype=np.uint32)
    for i in range(n):
        _drone(state, i, consts, active, ranges, azimuths, bank, buffers, idx_buf, image_out, feat_out, e)
    for i in range(n):
        _map_terms(state, i, consts, bank, maps, terms_out)
        _proximity_and_sum(i, consts, e, terms_out, sums_out)


@njit(cache=True)
def _banks(state, consts, feat_out):
    # bank / max_bank: the feature every other drone sees, and each drone's own first feature
    n = state.shape[0]
    bank = np.empty(n)
    max_bank = consts[C_MAX_BANK]
    for i in range(n):
        bank[i] = state[i, 3] / max_bank
        feat_out[i, 0] = bank[i]
    return bank


PARALLEL_MIN_DRONES = 16  # from this swarm size on, the world steps with the threaded kernels


@njit(parallel=True, cache=True)
def observe_parallel(state, consts, active, ranges, azimuths, maps, image_out, feat_out, terms_out, sums_out):
    """:func:`observe` with the drones split over numba's threads: the same values, bit for bit.

    A thread takes drone k's camera and pair row together with drone
    N - 1 - k's (the two rows visit N - 1 pairs in all, so the threads get equal
    shares), and the drone's map terms. A pair writes only its own two feature
    blocks and proximity terms; the proximity sums come after the threads, per
    drone, in partner order as in :func:`observe` (one parallel region per step:
    starting one costs about 4 us here).
    """
    n = state.shape[0]
    bank = _banks(state, consts, feat_out)
    e = np.zeros((n, n))
    for k in prange((n + 1) // 2):
        # scratch per iteration: small allocations (one (N, pixels) block would be mapped anew every step)
        buffers = np.empty((2, azimuths.shape[1]))
        idx_buf = np.empty(azimuths.shape[1] * ranges.shape[0], dtype=np.uint32)
        _drone(state, k, consts, active, ranges, azimuths, bank, buffers, idx_buf, image_out, feat_out, e)
        _map_terms(state, k, consts, bank, maps, terms_out)
        j = n - 1 - k
        if j != k:
            _drone(state, j, consts, active, ranges, azimuths, bank, buffers, idx_buf, image_out, feat_out, e)
            _map_terms(state, j, consts, bank, maps, terms_out)
    # r4 needs every pair: after the threads, on one (N^2 additions, a few us at N = 50)
    for i in range(n):
        _proximity_and_sum(i, consts, e, terms_out, sums_out)


@njit(cache=True)
def step(state, actions, threaded, consts, active, ranges, azimuths, maps, image_out, feat_out, terms_out, sums_out):
    """:func:`advance` then :func:`observe` (``threaded``: :func:`observe_parallel`) in one call,
    for steps without a cell update."""
    bad = advance(state, actions, consts)
    if bad < 0:
        if threaded:
            observe_parallel(state, consts, active, ranges, azimuths, maps, image_out, feat_out, terms_out, sums_out)
        else:
            observe(state, consts, active, ranges, azimuths, maps, image_out, feat_out, terms_out, sums_out)
    return bad


@njit(cache=True)
def step_many(
    actions,
    states,
    consts,
    actives,
    ranges,
    azimuths,
    maps,
    tracks,
    track_rows,
    image_out,
    feat_out,
    terms_out,
    sums_out,
):
    """:func:`step` (unthreaded) for the E swarms of a lockstep batch in one call.

    Every per-swarm argument of :func:`step` is a typed list with one entry per
    swarm; ``actions`` and the outputs hold the swarms' rows one after another
    (swarm e's N rows from ``e * N``). Each swarm's drone positions are also
    written to row ``track_rows[e]`` of ``tracks[e]`` (T, N, 2). The same calls
    as :func:`step` on the same arrays: the same values, bit for bit.

    Returns -1, or the row ``e * N + i`` of the first invalid action (the swarms
    before e have stepped, swarm e and the ones after it have not).
    """
    for e in range(len(states)):
        state = states[e]
        n = state.shape[0]
        lo = e * n
        c = consts[e]
        bad = advance(state, actions[lo : lo + n], c)
        if bad >= 0:
            return lo + bad
        observe(
            state,
            c,
            actives[e],
            ranges[e],
            azimuths[e],
            maps[e],
            image_out[lo : lo + n],
            feat_out[lo : lo + n],
            terms_out[lo : lo + n],
            sums_out[lo : lo + n],
        )
        track, row = tracks[e], track_rows[e]
        for i in range(n):
            track[row, i, 0] = state[i, 0]
            track[row, i, 1] = state[i, 1]
    return -1


@njit(cache=True)
def _envelope_pass(f, n, out, v, zn, zd):
    """Exact 1-D squared distance transform (Felzenszwalb & Huttenlocher 2012) in integers.

    The breakpoints between parabolas are kept as fractions zn / zd (zd > 0), so
    every comparison is exact and no division is needed.
    """
    k = 0
    v[0] = 0
    for q in range(1, n):
        fq = f[q] + q * q
        while True:
            p = v[k]
            num = fq - (f[p] + p * p)
            den = 2 * (q - p)
            # drop parabola k while the new breakpoint num / den <= z[k] (z[0] = -infinity)
            if k > 0 and num * zd[k] <= zn[k] * den:
                k -= 1
            else:
                break
        k += 1
        v[k] = q
        zn[k] = num
        zd[k] = den
    last = k
    k = 0
    for q in range(n):
        while k < last and zn[k + 1] < q * zd[k + 1]:
            k += 1
        p = v[k]
        out[q] = (q - p) * (q - p) + f[p]


@njit(cache=True)
def _column_pass(active, col):
    """Squared distance (cells) from every cell to the nearest active cell of its column.

    ``_FAR`` where the column has no active cell. Two sweeps per column, in integers.
    """
    h, w = active.shape
    for c in range(w):
        col[0, c] = 0 if active[0, c] else _FAR
    for r in range(1, h):
        for c in range(w):
            col[r, c] = 0 if active[r, c] else min(col[r - 1, c] + 1, _FAR)
    for r in range(h - 2, -1, -1):
        for c in range(w):
            up = col[r + 1, c] + 1
            if up < col[r, c]:
                col[r, c] = up
    for r in range(h):
        for c in range(w):
            d = col[r, c]
            col[r, c] = d * d if d < _FAR else _FAR


@njit(cache=True)
def column_sq_distance(active, out):
    """:func:`_column_pass` into the float array ``out`` (its integers are exact there).

    What the step reads for r1: a drone's distance to the nearest active cell
    is then the least of W sums on its row (:func:`observe`), so a cell update
    costs two sweeps of the map instead of the whole transform.
    """
    h, w = active.shape
    col = np.empty((h, w), dtype=np.int64)
    _column_pass(active, col)
    for r in range(h):
        for c in range(w):
            out[r, c] = float(col[r, c])


@njit(cache=True)
def distance_to_active(active, scale, out):
    """Euclidean distance from every cell to the nearest active cell, times ``scale``.

    Same values as ``scipy.ndimage.distance_transform_edt(~active) * scale``;
    the caller handles a map with no active cell. Exact, in integers: the
    distance along each column by two sweeps, then the lower envelope of
    parabolas along each row.
    """
    h, w = active.shape
    col = np.empty((h, w), dtype=np.int64)
    _column_pass(active, col)
    g = np.empty(w, dtype=np.int64)
    v = np.empty(w, dtype=np.int64)
    zn = np.empty(w, dtype=np.int64)
    zd = np.empty(w, dtype=np.int64)
    for r in range(h):
        _envelope_pass(col[r], w, g, v, zn, zd)
        for c in range(w):
            out[r, c] = math.sqrt(g[c]) * scale


@njit(cache=True)
def disk_update_inactive(old, new, half_widths, count):
    """Bring an inactive-cell count map from map ``old`` to map ``new`` (0/1 arrays).

    ``count[y, x]`` holds the number of inactive cells within the disk around
    (y, x); only the cells where ``old`` and ``new`` differ are visited, so an
    update costs O(changed cells x disk area).
    """
    h, w = new.shape
    r = (half_widths.shape[0] - 1) // 2
    for y in range(h):
        for x in range(w):
            d = np.int32(new[y, x]) - np.int32(old[y, x])
            if d == 0:
                continue
            for i in range(2 * r + 1):
                yy = y + i - r
                if yy < 0 or yy >= h:
                    continue
                half = half_widths[i]
                lo = max(x - half, 0)
                hi = min(x + half + 1, w)
                for xx in range(lo, hi):
                    count[yy, xx] -= d


@njit(cache=True)
def disk_sum(values, half_widths, out):
    """Sum of ``values`` over a disk around every cell, zero outside the map.

    ``half_widths[i]`` is the disk's half-width on row offset ``i - r``.
    """
    h, w = values.shape
    r = (half_widths.shape[0] - 1) // 2
    # row prefix sums of a zero-padded copy: no bounds checks in the inner loop
    prefix = np.zeros((h + 2 * r, w + 2 * r + 1), dtype=np.int32)
    for y in range(h):
        acc = 0
        row = prefix[y + r]
        for x in range(w):
            acc += values[y, x]
            row[x + r + 1] = acc
        for x in range(w + r + 1, w + 2 * r + 1):
            row[x] = acc
    out[:, :] = 0
    for i in range(2 * r + 1):
        half = half_widths[i]
        for y in range(h):
            row = prefix[y + i]
            o = out[y]
            for x in range(w):
                o[x] += row[x + r + half + 1] - row[x + r - half]


@njit(cache=True)
def fire_log_keep(burning, log_kernel, out):
    """Sum over burning neighbours of log(1 - w d^-2) for every cell; returns how many cells are < 0."""
    h, w = burning.shape
    kh = log_kernel.shape[0] // 2
    out[:, :] = 0.0
    for y in range(h):
        for x in range(w):
            if not burning[y, x]:
                continue
            for dy in range(-kh, kh + 1):
                yy = y + dy
                if yy < 0 or yy >= h:
                    continue
                for dx in range(-kh, kh + 1):
                    xx = x + dx
                    if 0 <= xx < w:
                        out[yy, xx] += log_kernel[dy + kh, dx + kh]
    count = 0
    for y in range(h):
        for x in range(w):
            if out[y, x] < 0.0:
                count += 1
    return count


@njit(cache=True)
def fire_advance(burning, fuel, log_keep, uniforms):
    """Burn one unit of fuel, ignite candidates, update ``burning`` in place.

    ``uniforms`` holds one U(0, 1) draw per cell with ``log_keep < 0``, in
    row-major order; such a cell ignites when its draw is below
    ``1 - exp(log_keep)``.
    """
    h, w = burning.shape
    j = 0
    for y in range(h):
        for x in range(w):
            was = burning[y, x]
            if was and fuel[y, x] > 0:
                fuel[y, x] -= 1
            lk = log_keep[y, x]
            ignited = False
            if lk < 0.0:
                ignited = uniforms[j] < -math.expm1(lk)
                j += 1
            burning[y, x] = (was or ignited) and fuel[y, x] > 0


@njit(cache=True)
def block_shares(active, blocks, out):
    """The share of active cells in each of the ``blocks`` x ``blocks`` square blocks of ``active``, into ``out``.

    Row-major over the blocks, as ``active.reshape(b, s, b, s).mean(axis=(1, 3)).ravel()``
    (``s`` = side / b) and to the bit: an integer count over the block's cell count in
    float64, then rounded into ``out``'s float32.
    """
    size = active.shape[0] // blocks
    cells = float(size * size)
    for bi in range(blocks):
        for bj in range(blocks):
            count = 0
            for i in range(bi * size, (bi + 1) * size):
                for j in range(bj * size, (bj + 1) * size):
                    if active[i, j]:
                        count += 1
            out[bi * blocks + bj] = count / cells
