"""Compiled inner loops of the swarm step.

Everything that runs once per drone per step lives here, compiled with numba:
the kinematics, the camera, the relative features and the per-drone reward
lookups. The map-dependent reward terms are precomputed at cell updates (see
:mod:`surveillance_env.rewards`), so a step costs O(N * pixels + N^2).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

TWO_PI = 2.0 * math.pi


@njit(cache=True)
def advance(positions, headings, banks, actions, bank_step, max_bank, turn_coef, step_len, world_size):
    """Apply one decision step to every drone in place.

    Returns -1 when every action was valid, else the index of the first drone
    whose action is not 0 or 1 (and then nothing is changed).
    """
    n = positions.shape[0]
    for i in range(n):
        a = actions[i]
        if a != 0 and a != 1:
            return i
    for i in range(n):
        b = banks[i] + (bank_step if actions[i] == 0 else -bank_step)
        if b > max_bank:
            b = max_bank
        elif b < -max_bank:
            b = -max_bank
        banks[i] = b
        h = (headings[i] + turn_coef * math.tan(b)) % TWO_PI
        headings[i] = h
        x = positions[i, 0] + step_len * math.cos(h)
        y = positions[i, 1] + step_len * math.sin(h)
        positions[i, 0] = min(max(x, 0.0), world_size)
        positions[i, 1] = min(max(y, 0.0), world_size)
    return -1


@njit(cache=True)
def _wrap_unit(x):
    # maps an angle in turns to (-0.5, 0.5]
    return x - math.ceil(x - 0.5)


@njit(cache=True)
def observe(
    positions, headings, banks, active, ranges, az_cos, az_sin, cell_size, clamp,
    max_bank, feature_range, dist_map, inactive_map, lambdas, dist_scale, disk_area,
    prox_scale, image_out, feat_out, terms_out,
):
    """Camera images, relative features and the four reward terms of every drone."""
    n = positions.shape[0]
    n_rows, n_cols = active.shape
    n_rings = ranges.shape[0]
    n_az = az_cos.shape[0]
    for i in range(n):
        px = positions[i, 0]
        py = positions[i, 1]
        ch = math.cos(headings[i])
        sh = math.sin(headings[i])
        for j in range(n_az):
            c = ch * az_cos[j] - sh * az_sin[j]
            s = sh * az_cos[j] + ch * az_sin[j]
            for k in range(n_rings):
                ix = int(math.floor((px + ranges[k] * c) / cell_size))
                iy = int(math.floor((py + ranges[k] * s) / cell_size))
                if clamp:
                    ix = min(max(ix, 0), n_cols - 1)
                    iy = min(max(iy, 0), n_rows - 1)
                    image_out[i, 0, k, j] = active[iy, ix]
                elif 0 <= ix < n_cols and 0 <= iy < n_rows:
                    image_out[i, 0, k, j] = active[iy, ix]
                else:
                    image_out[i, 0, k, j] = 0
        # features: own bank, then (range, bearing, reverse bearing, bank) of every other drone
        feat_out[i, 0] = banks[i] / max_bank
        col = 1
        prox = 0.0
        for m in range(n):
            if m == i:
                continue
            dx = positions[m, 0] - px
            dy = positions[m, 1] - py
            rho = math.sqrt(dx * dx + dy * dy)
            feat_out[i, col] = rho / feature_range
            feat_out[i, col + 1] = _wrap_unit((math.atan2(dy, dx) - headings[i]) / TWO_PI)
            feat_out[i, col + 2] = _wrap_unit((math.atan2(-dy, -dx) - headings[m]) / TWO_PI)
            feat_out[i, col + 3] = banks[m] / max_bank
            col += 4
            prox += math.exp(-rho / prox_scale)
        cx = min(max(int(math.floor(px / cell_size)), 0), n_cols - 1)
        cy = min(max(int(math.floor(py / cell_size)), 0), n_rows - 1)
        nb = banks[i] / max_bank
        terms_out[i, 0] = -lambdas[0] * dist_map[cy, cx] / dist_scale
        terms_out[i, 1] = -lambdas[1] * inactive_map[cy, cx] / disk_area
        terms_out[i, 2] = -lambdas[2] * nb * nb
        terms_out[i, 3] = -lambdas[3] * prox


_FAR = 1e20  # stands for "no active cell on this line" in the distance transform


@njit(cache=True)
def _envelope_pass(f, n, out, v, z):
    # exact 1-D squared distance transform (Felzenszwalb & Huttenlocher 2012)
    k = 0
    v[0] = 0
    z[0] = -_FAR
    z[1] = _FAR
    for q in range(1, n):
        while True:
            p = v[k]
            s = ((f[q] + q * q) - (f[p] + p * p)) / (2.0 * (q - p))
            if s <= z[k] and k > 0:
                k -= 1
            else:
                break
        if s <= z[k]:
            # k == 0 and the new parabola dominates the first one everywhere
            v[0] = q
            z[0] = -_FAR
            z[1] = _FAR
            continue
        k += 1
        v[k] = q
        z[k] = s
        z[k + 1] = _FAR
    k = 0
    for q in range(n):
        while z[k + 1] < q:
            k += 1
        p = v[k]
        out[q] = (q - p) * (q - p) + f[p]


@njit(cache=True)
def distance_to_active(active, scale, out):
    """Euclidean distance from every cell to the nearest active cell, times ``scale``.

    Same values as ``scipy.ndimage.distance_transform_edt(~active) * scale``;
    the caller handles a map with no active cell.
    """
    h, w = active.shape
    n = max(h, w)
    f = np.empty(n)
    g = np.empty(n)
    v = np.empty(n, dtype=np.int64)
    z = np.empty(n + 1)
    tmp = np.empty((h, w))
    for c in range(w):
        for r in range(h):
            f[r] = 0.0 if active[r, c] else _FAR
        _envelope_pass(f, h, g, v, z)
        for r in range(h):
            tmp[r, c] = g[r]
    for r in range(h):
        for c in range(w):
            f[c] = tmp[r, c]
        _envelope_pass(f, w, g, v, z)
        for c in range(w):
            out[r, c] = math.sqrt(g[c]) * scale


@njit(cache=True)
def disk_sum(values, half_widths, out):
    """Sum of ``values`` over a disk around every cell, zero outside the map.

    ``half_widths[i]`` is the disk's half-width on row offset ``i - r``.
    """
    h, w = values.shape
    r = (half_widths.shape[0] - 1) // 2
    prefix = np.zeros((h, w + 1), dtype=np.int32)
    for y in range(h):
        acc = 0
        for x in range(w):
            acc += values[y, x]
            prefix[y, x + 1] = acc
    for y in range(h):
        for x in range(w):
            total = 0
            for i in range(2 * r + 1):
                yy = y + i - r
                if yy < 0 or yy >= h:
                    continue
                half = half_widths[i]
                lo = max(x - half, 0)
                hi = min(x + half + 1, w)
                total += prefix[yy, hi] - prefix[yy, lo]
            out[y, x] = total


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
