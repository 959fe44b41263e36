"""Greedy actions from mostly float32 arithmetic, proven to be the ones float64 gives.

Validation flies a model greedily on float64 Q-values
(:class:`~experiments.lockstep.ModelPolicy`) because a float32 argmax at a
near-tie flips between CPUs. float64 costs 4-6x float32 on this small network
(``benchmarks/certify_float32.py``). :class:`GapCertificate` evaluates the
compact network's convolutions in float32 and its dense layers in float64,
together with a rigorous bound on how far the computed *gap* between the two
actions' Q-values can lie from the exact one. Where the gap is larger than
its bound, its sign is the sign of the exact gap, and so the action float64
picks. (float64 is itself within ~1e-13 relative of exact, the premise the
float64 path already rests on.) Only the other rows, well under 1 % of them
on the committed models, are evaluated again in float64.

The bound
---------
``u = 2**-24`` and ``gamma_n = n u / (1 - n u)`` (float32; ``gamma64_n`` the
same with ``2**-53``). A sum of n given terms, in any order, lies within
``gamma_{n-1}`` times the sum of their magnitudes of the exact sum; a dot
product of n products (rounded, or fused in FMAs) plus a bias within
``gamma_{n+1} (|W| |x| + |b|)``. ReLU is exact and 1-Lipschitz.

* **conv1 and conv2 by lookup.** The image holds only 0 and 1, so each of
  conv1's windows is one of 512 patterns, and conv2 is a sum over its 9 taps
  of ``P[tap, pattern] = W2[tap] relu(conv1(pattern))``. Where the image is
  dark a unit of conv2 sums the rows of pattern 0 (and of the padding), so
  its value ``D0`` depends on its place only; a unit that sees lit pixels is
  ``D0`` plus, for each tap whose pattern ``k`` is not 0, the difference
  ``D[tap, k] = P[tap, k] - P[tap, 0]``. Both are computed in float64 and
  rounded to float32 once (:class:`Conv12Lookup`): ``D`` within
  ``r |D| + s`` of exact (``r`` the largest relative rounding of its
  entries, ``s`` float64's own ~1e-13 of the sums behind them), ``D0``
  within its own rounding and float64's. The float32 sum of at most 10 terms
  is within ``gamma_10`` of the sum of their magnitudes, so conv2's
  pre-activation is within
  ``e2 = (r + gamma_10) sum_lit |D| + (gamma_10 |D0| + err(D0) + sum_taps s)``
  of exact, the kernel summing the rows it adds and their magnitudes: a
  float32 convolution's 146-term dot products become sums of a few terms (a
  bound about 15x tighter), and a dark unit, or a window of conv3 whose
  units are all dark, takes values made once per image size. After the ReLU
  ``e2`` is 0 where the side is certainly negative (``y < -e2``: the exact
  output is 0 too).
* **conv3** runs in float32, a compiled sum of products (:func:`_conv3_32`); its
  pre-activation is within ``e3 = |W3| e2 + gamma_{289} (|W3| x2 + |b3|)`` of
  exact, both products bounded from the per-channel maxima of ``x2`` and
  ``e2`` over each window; ``e3`` is 0 after the ReLU where the side is
  certainly negative.
* **The dense layers** run in float64 on those float32 values. Each carries
  the worst case ``pre = |W| e_in + rho`` of its pre-activation, ``rho`` its
  own float64 rounding (``2 gamma64 (|W| |x| + |b|)``, bounded from ``max |x|``).
  A pre-activation ``y`` with ``|y| > pre`` has the exact pre-activation's
  sign. Where every side is certain the network is linear between the
  computed point and the exact one, so the gap's error is
  ``G3 . d3 + sum_l G_l . d_l``, with ``G`` the gap's gradient through the
  certain sides, ``|d3| <= e3`` conv3's output error and ``|d_l| <= rho_l``.
  A unit of uncertain side is cut from the gradient and adds ``|G| pre``
  instead (its output is off by at most ``pre``).

So ``|g - g_exact| <= |G3| . e3 + sum_l (|G_l| . rho_l + sum_uncertain |G| pre)``.
The gradient is computed in float32; its own error is second order: at most
``c`` times the worst case ``|w0 - w1| . e`` per term, ``c`` the sum of
``gamma_{K+1}`` over the products on its way back, which is added for every
term, doubled. Bound quantities summed in float32 are inflated for their own
rounding and rounded up where they are stored in float32, the final sum gets
a factor 1 + 1e-3, 1e-12 of the outputs' size (``|Q0| + |Q1|`` at most) covers
float64's own rounding of them (the reference compares them, or a softmax of
them) and 1e-20 underflow. A row is certified when ``|g| > MARGIN * bound``;
:data:`MARGIN` = 2 leaves room for what the argument does not see. (On the
committed models the bound is 600-1000 times the error actually made.)

Every step is this module's compiled loops (:mod:`experiments._simd`), sums of products by
construction: the lookups, conv3, then the rest of each row at once (:func:`_tail`: conv3's bound,
the dense layers, the gap, the gradient and the bound, in a scratch of a few kB that stays in the
cache). torch's float32 settings (``torch.set_float32_matmul_precision``, oneDNN's
``fp32_precision``), which may let its kernels multiply in bfloat16 or TF32, do not reach them.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numba import njit

from experiments._simd import (
    add,
    fma,
    load,
    mul,
    narrow,
    relu,
    splat,
    store,
    vabs,
    vmax,
    widen_hi,
    widen_lo,
    zero_below,
)

#: A row is certified when its gap exceeds MARGIN times the bound (module docstring).
MARGIN = 2.0
_U = 2.0**-24
#: Relative slack for bound quantities summed in float32 from at most 100 nonnegative terms (gamma(100) < 1e-5).
_SLACK = 1e-5


def gamma(n: int) -> float:
    """``n u / (1 - n u)`` for float32's unit roundoff u = 2**-24: the relative bound of an (n+1)-term sum."""
    return n * _U / (1.0 - n * _U)


def gamma64(n: int) -> float:
    """:func:`gamma` for float64's unit roundoff 2**-53."""
    return n * 2.0**-53 / (1.0 - n * 2.0**-53)


def unsupported(net64: Any, n_actions: int) -> str | None:
    """Why :class:`GapCertificate` cannot run ``net64`` (a float64 compact Q-network), or None if it can."""
    if n_actions != 2:
        return f"{n_actions} actions (the certificate is for two)"
    return unsupported_image_branch(net64)


def unsupported_image_branch(net64: Any) -> str | None:
    """Why conv1 and conv2 of ``net64`` cannot be looked up (:func:`conv12_table`, :class:`Float64Lookup`), or None."""
    import torch.nn as nn

    fe = getattr(net64, "features_extractor", None)
    if getattr(fe, "net", None) != "compact":
        return f"the {getattr(fe, 'net', type(net64).__name__)!r} network (the certificate is for the compact one)"
    convs = [m for m in fe.image_net if isinstance(m, nn.Conv2d)]
    if len(convs) != 3 or any(
        (m.kernel_size, m.stride, m.padding, m.dilation, m.groups) != ((3, 3), (2, 2), (1, 1), (1, 1), 1) for m in convs
    ):
        return "an image branch other than three 3x3 convolutions of stride 2"
    if convs[0].in_channels != 1:
        return "an image of more than one channel"
    for seq in (fe.image_net, fe.feature_net):
        after = list(seq)[1:] + [None]
        if any(isinstance(m, nn.Linear) and not isinstance(nxt, nn.ReLU) for m, nxt in zip(seq, after)):
            return "a dense layer of the features extractor without a ReLU after it"
    return None


def conv12_table(w1: Any, b1: Any, w2: Any, b2: Any) -> np.ndarray:
    """conv2 as sums of table rows, float64: ``(9 * 513 + 1, c2)`` (:class:`Float64Lookup`).

    ``w1`` (c1, 1, 3, 3), ``b1`` (c1,), ``w2`` (c2, c1, 3, 3), ``b2`` (c2,): float32 arrays. Row
    ``513 t + k`` holds ``P[t, k] = W2[tap t] relu(conv1(pattern k))``. A pattern's bit
    ``3 dy + dx`` says whether conv1's window has its pixel ``(dy, dx)`` lit; taps are in the order
    ``3 dy + dx`` of conv2's window; pattern 512 is a zero row (outside conv1's output: conv2's zero
    padding). The last row is ``b2``.
    """
    p64, _, b2 = _conv12_parts(w1, b1, w2, b2)
    c2 = p64.shape[2]
    table = np.zeros((9, 513, c2))
    table[:, :512] = p64
    return np.ascontiguousarray(np.concatenate((table.reshape(-1, c2), b2[None])))


class Conv12Lookup:
    """conv1 and conv2 of a 0/1 image by float32 lookup, with their bounds (module docstring).

    ``w1`` (c1, 1, 3, 3), ``b1`` (c1,), ``w2`` (c2, c1, 3, 3), ``b2`` (c2,): float32 arrays. The table
    ``(9 * 513, c2)`` holds ``D[t, k] = P[t, k] - P[t, 0]`` rounded to float32 (taps and patterns as
    in :func:`conv12_table`; the rows of patterns 0 and 512 are never read); what a dark image gives
    is made once per image size (:meth:`dark`).
    """

    def __init__(self, w1: Any, b1: Any, w2: Any, b2: Any) -> None:
        p64, size, b2 = _conv12_parts(w1, b1, w2, b2)
        self.p64, self.size, self.b2 = p64, size, b2
        d64 = p64 - p64[:, :1]
        dsize = size + size[:, :1]  # the sums of magnitudes behind a difference
        d32 = d64.astype(np.float32)
        rounding = np.abs(d32.astype(np.float64) - d64)
        nonzero = d32 != 0
        r = float((rounding[nonzero] / np.abs(d32[nonzero].astype(np.float64))).max(initial=0.0))
        # float64's own error, generously 1e-13 of the sums of magnitudes behind an entry, and what rounds to 0
        self.s = (1e-13 * dsize + np.where(nonzero, 0.0, rounding)).max(axis=1).sum(axis=0)  # (c2,): every tap's worst
        up = np.float32(np.inf)  # rounded up to float32: still bounds
        self.scale = np.nextafter(np.float32((r + gamma(10)) * (1 + 1e-6)), up)
        table = np.zeros((9, 513, d32.shape[2]), dtype=np.float32)
        table[:, :512] = d32
        self.table = _pad_channels(table.reshape(-1, d32.shape[2]), 16)
        self._dark: dict[tuple[int, int], tuple[np.ndarray, ...]] = {}

    def dark(self, h: int, w: int) -> tuple[np.ndarray, ...]:
        """For an ``h`` x ``w`` image: ``D0`` and each unit's base bound ``(h2, w2, c2)`` float32, a dark
        unit's ``x2`` and ``e2`` ``(2, h2, w2, c2)`` and a dark window's maxima ``(2, h3, w3, c2)`` (``c2``
        padded to a multiple of 16, as in :meth:`__call__`)."""
        if (h, w) not in self._dark:
            h1, w1 = _out(h), _out(w)
            h2, w2, h3, w3 = _out(h1), _out(w1), _out(_out(h1)), _out(_out(w1))
            c2 = len(self.b2)
            d0, size0 = np.tile(self.b2, (h2, w2, 1)), np.zeros((h2, w2, c2))
            for i in range(h2):
                for j in range(w2):
                    for t in range(9):
                        y, x = 2 * i - 1 + t // 3, 2 * j - 1 + t % 3
                        if 0 <= y < h1 and 0 <= x < w1:  # inside conv1's output: pattern 0 (else padding: 0)
                            d0[i, j] += self.p64[t, 0]
                            size0[i, j] += self.size[t, 0]
            d0_32 = d0.astype(np.float32)
            err0 = np.abs(d0_32.astype(np.float64) - d0) + 1e-13 * (size0 + np.abs(self.b2))
            base = (gamma(10) * np.abs(d0_32.astype(np.float64)) + err0 + self.s) * (1 + 1e-6)
            base = np.nextafter(base.astype(np.float32), np.float32(np.inf))
            d0_32, base = _pad_channels(d0_32, 16), _pad_channels(base, 16)
            units, pooled = _dark_constants(d0_32, base, self.scale, np.float32(1 + _SLACK), h, w, h3, w3)
            self._dark[(h, w)] = (d0_32, base, units, pooled)
        return self._dark[(h, w)]

    def __call__(self, image: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """conv2's ReLU ``x2`` ``(rows, h2, w2, c2)`` of ``image`` ``(rows, H, W)`` (uint8, 0/1) and the
        per-channel maxima of ``x2`` and its bound ``e2`` over conv3's windows ``(2, rows, h3, w3, c2)``;
        ``c2`` is conv2's channel count padded with zero channels to a multiple of 16 (:func:`_conv12`)."""
        d0, base, units, pooled = self.dark(image.shape[1], image.shape[2])
        x2, pooled, _ = _conv12(image, self.table, self.scale, d0, base, units, pooled, np.float32(1 + _SLACK), True)
        return x2, pooled


def _conv12_parts(w1: Any, b1: Any, w2: Any, b2: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``P`` in float64 ``(9, 512, c2)``, the sums of magnitudes behind its entries, and ``b2`` (float64)."""
    w1 = np.asarray(w1, dtype=np.float64).reshape(-1, 9)
    b1 = np.asarray(b1, dtype=np.float64)
    w2 = np.asarray(w2, dtype=np.float64)
    b2 = np.asarray(b2, dtype=np.float64)
    c2, c1 = w2.shape[:2]
    codes = (np.arange(512)[:, None] >> np.arange(9)[None, :]) & 1  # (512, 9)
    x1 = np.maximum(codes @ w1.T + b1, 0.0)  # (512, c1): conv1's output for each pattern, float64
    taps = w2.reshape(c2, c1, 9).transpose(2, 1, 0)  # (9, c1, c2)
    p64 = np.einsum("kc,tco->tko", x1, taps)
    size = np.einsum("kc,tco->tko", codes @ np.abs(w1.T) + np.abs(b1), np.abs(taps))
    return p64, size, b2


@dataclass(frozen=True)
class Layers:
    """The weights of a network :class:`GapCertificate` can run, whatever package built it.

    ``convs``: three 3x3 convolutions of stride 2 and padding 1 over a one-channel 0/1 image, each
    followed by a ReLU, their output flattened channel by channel (torch's order); ``image_fc``:
    dense layers with ReLU on that flattened output (may be empty); ``feature_fc``: the same on the
    features (may be empty); ``head``: dense layers with ReLU on ``[image branch, feature branch]``;
    ``out``: the last dense layer, two outputs (Q-values or logits: the action is the larger one's
    index, 0 at a tie). Every entry is a ``(weight, bias)`` pair of tensors.
    """

    convs: tuple[tuple[Any, Any], ...]
    image_fc: tuple[tuple[Any, Any], ...]
    feature_fc: tuple[tuple[Any, Any], ...]
    head: tuple[tuple[Any, Any], ...]
    out: tuple[Any, Any]


def compact_layers(net64: Any) -> Layers:
    """The :class:`Layers` of this package's compact Q-network (:func:`unsupported` must return None for it)."""
    import torch.nn as nn

    reason = unsupported(net64, int(net64.q_net[-1].out_features))
    if reason is not None:
        raise ValueError(f"GapCertificate cannot run {reason}")
    fe = net64.features_extractor

    def pairs(seq: Any, kind: type) -> tuple[tuple[Any, Any], ...]:
        return tuple((m.weight, m.bias) for m in seq if isinstance(m, kind))

    *head, out = pairs(net64.q_net, nn.Linear)
    return Layers(
        pairs(fe.image_net, nn.Conv2d),
        pairs(fe.image_net, nn.Linear),
        pairs(fe.feature_net, nn.Linear),
        tuple(head),
        out,
    )


def unsupported_layers(layers: Layers) -> str | None:
    """Why :class:`GapCertificate` cannot run ``layers``, or None if it can (shapes only: the kinds are the caller's)."""
    if len(layers.convs) != 3 or any(tuple(w.shape[2:]) != (3, 3) for w, _ in layers.convs):
        return "an image branch other than three 3x3 convolutions"
    if layers.convs[0][0].shape[1] != 1:
        return "an image of more than one channel"
    if layers.out[0].shape[0] != 2:
        return f"{layers.out[0].shape[0]} actions (the certificate is for two)"
    if not layers.head:
        return "no hidden layer after the two branches"
    return None


class GapCertificate:
    """The gap ``Q0 - Q1`` of every row and a rigorous bound on its error (module docstring).

    Parameters
    ----------
    network : SwarmQNetwork or Layers
        The float64 copy :func:`experiments.lockstep.float64_q_network` makes (its weights are the
        model's float32 ones, exactly; :func:`unsupported` must return None for it), or the
        :class:`Layers` of another network of the same shape (a BenchMARL policy's CNN,
        :func:`experiments.benchmarl_tasks.benchmarl_layers`). Two outputs: their difference is
        the gap, whether they are Q-values or logits.
    """

    #: Rows taken through conv1 to conv3 at a time, so that their conv2 output (1 MB of float32) stays in the cache
    #: (200 rows at once: 1.15x slower, measured).
    BLOCK_ROWS = 100

    def __init__(self, network: Any) -> None:
        import torch as th

        layers = network if isinstance(network, Layers) else compact_layers(network)
        reason = unsupported_layers(layers)
        if reason is not None:
            raise ValueError(f"GapCertificate cannot run {reason}")

        def f32(t: Any) -> Any:
            return t.detach().to(device="cpu", dtype=th.float32).contiguous()

        (w1, b1), (w2, b2), (w3, b3) = [(f32(w), f32(b)) for w, b in layers.convs]
        self.conv12 = Conv12Lookup(w1.numpy(), b1.numpy(), w2.numpy(), b2.numpy())
        self.w3, self.b3 = w3, b3
        c2p = self.conv12.table.shape[1]  # conv2's channels padded (the lookup's vectors)
        w3t = w3.numpy().transpose(2, 3, 1, 0)
        self.w3t = np.ascontiguousarray(np.pad(w3t, [(0, 0), (0, 0), (0, c2p - w3t.shape[2]), (0, -w3t.shape[3] % 32)]))
        self.b3p = _pad_channels(b3.numpy(), 32)
        self.g3 = gamma(w3[0].numel() + 1) * (1 + _SLACK)  # r3 and e3 are summed in float32 from window maxima
        # |W3| summed over the taps, (in, out): zero rows for the lookup's padding channels, outputs padded as conv3's
        s3t = w3.abs().sum((2, 3)).T.numpy()
        self.s3t = np.ascontiguousarray(np.pad(s3t, [(0, c2p - len(s3t)), (0, self.w3t.shape[3] - s3t.shape[1])]))

        self.image_fc = [_Dense(w, b) for w, b in layers.image_fc]
        self.feature_fc = [_Dense(w, b) for w, b in layers.feature_fc]
        self.head = [_Dense(w, b) for w, b in layers.head]
        out_w, out_b = f32(layers.out[0]).double(), f32(layers.out[1]).double()
        self.wd = (out_w[0] - out_w[1]).numpy()  # exact: two float32 apart
        self.bd = float(out_b[0] - out_b[1])
        self.wd32 = self.wd.astype(np.float32)
        # the outputs' size, for float64's own rounding of them (module docstring)
        self.wsize, self.bsize = (out_w.abs().sum(0)).numpy(), float(out_b.abs().sum())
        # the gradient's float32 rounding, per term: c times the worst case (module docstring)
        head = sum(gamma(d.w.shape[0] + 1) for d in self.head)
        below = max(sum(gamma(d.w.shape[0] + 1) for d in branch) for branch in (self.image_fc, self.feature_fc))
        terms = 1 + 2 * (len(self.image_fc) + len(self.feature_fc) + len(self.head))
        self.second_order = 2 * terms * (_U + head + below)

        self._tails: dict[tuple[int, int, int], tuple] = {}  # the dense layers packed per input size (_tail_for)
        self.rows_seen = 0
        self.rows_certified = 0

    def __call__(self, images: np.ndarray, features: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(gap, bound)``, float64 ``(rows,)``: a row's action is proven where ``|gap| > MARGIN * bound``.

        ``images`` ``(rows, 1, H, W)`` must hold only 0 and 1 (else every bound is infinite).
        """
        rows = len(images)
        if not binary(images):
            return np.zeros(rows), np.full(rows, np.inf)
        image = np.ascontiguousarray(images.reshape(rows, images.shape[-2], images.shape[-1]), dtype=np.uint8)
        f = np.ascontiguousarray(features, dtype=np.float64)  # float32 features: exact in float64
        h3, w3 = _out(_out(_out(image.shape[1]))), _out(_out(_out(image.shape[2])))
        tail = self._tail_for(h3, w3, f.shape[1])
        gap, bound = np.empty(rows), np.empty(rows)
        # channels last throughout: (rows, row, column, channel); conv1 to conv3 in blocks of rows whose
        # conv2 output stays in the cache between the lookup and conv3, then the rest of each row at once
        for lo in range(0, rows, self.BLOCK_ROWS):
            hi = min(lo + self.BLOCK_ROWS, rows)
            x2, pooled = self.conv12(image[lo:hi])
            y3 = _conv3_32(x2, self.w3t, self.b3p, self.w3.shape[1])
            gap[lo:hi], bound[lo:hi] = _tail(y3, pooled, f[lo:hi], self.s3t, *tail)
        self.rows_seen += rows
        self.rows_certified += int(np.count_nonzero(np.abs(gap) > MARGIN * bound))
        return gap, bound

    def _tail_for(self, h3: int, w3: int, n_features: int) -> tuple:
        """The dense layers packed for :func:`_tail` on conv3's ``h3`` x ``w3`` output and ``n_features`` features."""
        key = (h3, w3, n_features)
        if key not in self._tails:
            c3 = self.w3.shape[0]
            image_fc, feature_fc, head = list(self.image_fc), list(self.feature_fc), list(self.head)
            first = self._first_dense(c3, h3, w3, n_features)  # takes conv3's output (channels last)
            if image_fc:
                image_fc[0] = first
            else:
                head[0] = first
            self._tails[key] = _pack_tail(
                image_fc, feature_fc, head, h3 * w3 * len(self.b3p), n_features, np.abs(self.b3p),
                (self.g3, 1 + _SLACK, self.bd, self.bsize, self.second_order), self.wd, self.wd32, self.wsize,
            )  # fmt: skip
        return self._tails[key]

    def _first_dense(self, c3: int, h3: int, w3: int, n_features: int) -> _Dense:
        """The dense layer that takes conv3's output (the image FC's first, else the head's first, after which
        the feature branch's ``n_features`` columns come), its columns of conv3's output channels last (torch
        flattens channel, row, column)."""
        import torch as th

        layer = self.image_fc[0] if self.image_fc else self.head[0]
        n3 = c3 * h3 * w3
        expected = n3 if self.image_fc else n3 + (self.feature_fc[-1].w.shape[0] if self.feature_fc else n_features)
        if layer.w.shape[1] != expected:
            raise ValueError(
                f"the first dense layer takes {layer.w.shape[1]} inputs; conv3 gives {c3} x {h3} x {w3}"
                + ("" if self.image_fc else f" and the feature branch {expected - n3}")
            )
        columns = _channels_last_columns(layer.w.numpy(), c3, h3, w3, self.b3p.shape[0])  # conv3's padded channels
        return _Dense(th.from_numpy(columns), layer.b64)


class Float64Lookup:
    """A network in float64, conv1 and conv2 by lookup (float64 where nothing is certified).

    The float64 path runs a float64 copy of the network. Its first two convolutions act on a 0/1
    image, so they are sums of rows of a float64 table (:func:`conv12_table`'s ``P``, unrounded):
    the same float64 arithmetic as torch's float64 convolutions in another order (differences of
    ~1e-16 relative, which the float64 path's premise already admits), at a small fraction of their
    cost. conv3 and the dense layers after it are compiled float64 loops of the same kind
    (:func:`_conv3_64`, :func:`_dense64`: sums of products in input order, the zero inputs, about
    half of them, skipped, each row's bits its own). The recurrent network's validation uses its
    features (its LSTM state is float64, nothing in it is certified), and so do the rows
    :class:`GapCertificate` leaves to float64; :meth:`outputs` gives a whole network's outputs
    (BenchMARL's, from its :class:`Layers`).

    Parameters
    ----------
    network : SwarmQNetwork, RecurrentQNetwork or Layers
        A float64 copy (:func:`experiments.lockstep.float64_q_network`; :func:`unsupported_image_branch`
        must return None for it): its features extractor; or a network's :class:`Layers`
        (:func:`unsupported_layers` None): the whole network.
    """

    #: Rows taken through conv1 to conv3 at a time (200 at once: 1.3x slower, measured).
    BLOCK_ROWS = 50

    def __init__(self, network: Any) -> None:
        import torch as th

        if isinstance(network, Layers):
            layers, reason = network, unsupported_layers(network)
        else:
            reason = unsupported_image_branch(network)
            layers = None if reason else _extractor_layers(network)
        if reason is not None:
            raise ValueError(f"Float64Lookup cannot run {reason}")

        def f64(pair: tuple[Any, Any]) -> tuple[np.ndarray, np.ndarray]:
            return tuple(t.detach().to(device="cpu", dtype=th.float64).numpy() for t in pair)  # type: ignore[return-value]

        (w1, b1), (w2, b2), (w3, b3) = map(f64, layers.convs)
        self.table = _pad_channels(conv12_table(w1, b1, w2, b2), 8)  # the kernels' vectors: see _conv12_64, _conv3_64
        w3t = w3.transpose(2, 3, 1, 0)
        self.c3 = w3t.shape[3]
        extra_in = self.table.shape[1] - w3t.shape[2]  # zero inputs (the table's padding), skipped in _conv3_64
        self.w3t = np.ascontiguousarray(np.pad(w3t, [(0, 0), (0, 0), (0, extra_in), (0, -self.c3 % 32)]))
        self.b3 = _pad_channels(b3, 32)
        # the dense layers, each with its ReLU but the last, compiled (_dense64); the first on conv3's output
        # (the image branch's, else the head's) takes its columns channels last (_first_for)
        self.has_head = bool(layers.head)
        image_fc, head = list(layers.image_fc), list(layers.head)
        self._first = (image_fc or head)[0]
        self.image_first = bool(image_fc)
        self.image_fc = [_dense_weights(w, b) for w, b in image_fc[1:]]
        self.feature_fc = [_dense_weights(w, b) for w, b in layers.feature_fc]
        self.head = [_dense_weights(w, b) for w, b in (head if image_fc else head[1:])]
        self.out = _dense_weights(*layers.out) if self.has_head else None
        self._first_for: dict[tuple[int, int], tuple] = {}  # per conv3 output size: its columns channels last
        self._dark_sums: dict[tuple[int, int], np.ndarray] = {}

    def __call__(self, images: np.ndarray, features: np.ndarray) -> Any:
        """The features extractor's float64 output ``(rows, features)`` (a tensor), as the network computes it.

        ``images`` ``(rows, 1, H, W)`` must hold only 0 and 1.
        """
        import torch as th

        return th.from_numpy(self.features(images, features)[0])

    def features(self, images: np.ndarray, features: np.ndarray) -> tuple[np.ndarray, tuple]:
        """The two branches' float64 outputs side by side ``(rows, n)``, and the first dense layer channels last."""
        import torch as th

        rows = len(images)
        if not binary(images):
            raise ValueError("Float64Lookup needs images of 0 and 1")
        image = np.ascontiguousarray(images.reshape(rows, images.shape[-2], images.shape[-1]), dtype=np.uint8)
        shape = image.shape[1:]
        if shape not in self._dark_sums:
            self._dark_sums[shape] = _dark_sums(self.table, *shape)
        y3 = np.concatenate(
            [
                _conv3_64(
                    _conv12_64(image[lo : lo + self.BLOCK_ROWS], self.table, self._dark_sums[shape]), self.w3t, self.b3
                )
                for lo in range(0, rows, self.BLOCK_ROWS)
            ]
        )  # in blocks whose conv2 output (1 MB of float64) stays in the cache
        h3, w3 = y3.shape[1:3]
        if (h3, w3) not in self._first_for:  # torch flattens channel, row, column: conv3's output is channels last
            w, b = self._first
            columns = _channels_last_columns(w.detach().to(th.float64).numpy(), self.c3, h3, w3)
            self._first_for[(h3, w3)] = _dense_weights(th.from_numpy(columns), b)
        first = self._first_for[(h3, w3)]
        x = np.maximum(y3[..., : self.c3].reshape(rows, -1), 0.0)
        f = np.ascontiguousarray(features, dtype=np.float64)
        for wt, b, m in [first, *self.image_fc] if self.image_first else []:
            x = np.maximum(_dense64(x, None, wt, b)[0][:, :m], 0.0)
        for wt, b, m in self.feature_fc:
            f = np.maximum(_dense64(f, None, wt, b)[0][:, :m], 0.0)
        return np.concatenate((x, f), axis=1), first

    def outputs(self, images: np.ndarray, features: np.ndarray) -> np.ndarray:
        """The whole network's float64 outputs ``(rows, outputs)`` (built from :class:`Layers`)."""
        if not self.has_head:
            raise ValueError("this Float64Lookup holds a features extractor only")
        x, first = self.features(images, features)
        for wt, b, m in self.head if self.image_first else [first, *self.head]:
            x = np.maximum(_dense64(x, None, wt, b)[0][:, :m], 0.0)
        wt, b, m = self.out
        return _dense64(x, None, wt, b)[0][:, :m]


class RecurrentFloat64:
    """One step of the recurrent network in float64 compiled loops (its validation: nothing in an LSTM is certified).

    The features by :class:`Float64Lookup`, the dense layers before the LSTM and the Q-values after
    it by :func:`_dense64`, each LSTM layer's gates by one :func:`_dense64` on ``[x, h]`` (its two
    weight matrices side by side, its two biases added in float64) and :func:`_lstm_cell`: torch's
    float64 arithmetic in another order, which the float64 path's premise admits, each row's bits its
    own (no padded batches needed).

    Parameters
    ----------
    net64 : RecurrentQNetwork
        A float64 copy (:func:`experiments.lockstep.float64_q_network`) with ReLU after its dense layers
        before the LSTM, and a plain LSTM (biases, one direction, no projection).
    lookup : Float64Lookup, optional
        Its features extractor's, where the caller has made it already.
    """

    def __init__(self, net64: Any, lookup: Float64Lookup | None = None) -> None:
        import torch as th
        import torch.nn as nn

        self.lookup = lookup if lookup is not None else Float64Lookup(net64)
        pre = list(net64.pre_lstm)
        if any(isinstance(m, nn.Linear) and not isinstance(nxt, nn.ReLU) for m, nxt in zip(pre, [*pre[1:], None])):
            raise ValueError("RecurrentFloat64 cannot run a dense layer before the LSTM without a ReLU after it")
        self.pre = [_dense_weights(m.weight, m.bias) for m in pre if isinstance(m, nn.Linear)]
        lstm = net64.lstm
        if not lstm.bias or lstm.bidirectional or getattr(lstm, "proj_size", 0):
            raise ValueError("RecurrentFloat64 runs an LSTM with biases, of one direction, without projection")
        self.hidden = lstm.hidden_size
        self.gates = []
        for k in range(lstm.num_layers):
            w = [getattr(lstm, f"{name}_l{k}").detach() for name in ("weight_ih", "weight_hh", "bias_ih", "bias_hh")]
            self.gates.append(_dense_weights(th.cat((w[0], w[1]), dim=1), w[2] + w[3]))
        self.out = _dense_weights(net64.q_out.weight, net64.q_out.bias)

    def step(self, images: np.ndarray, features: np.ndarray, h: np.ndarray, c: np.ndarray) -> tuple[np.ndarray, ...]:
        """Q-values ``(rows, actions)`` and the new state ``(h, c)``, each ``(layers, rows, hidden)``, of one step
        from the state ``(h, c)``; ``images`` ``(rows, 1, H, W)`` must hold only 0 and 1."""
        x = self.lookup.features(images, features)[0]
        for wt, b, m in self.pre:
            x = np.maximum(_dense64(x, None, wt, b)[0][:, :m], 0.0)
        h_new, c_new = np.empty_like(h), np.empty_like(c)
        for k, (wt, b, _) in enumerate(self.gates):  # the gates padded: the cell reads 4 hidden of them
            gates = _dense64(np.concatenate((x, h[k]), axis=1), None, wt, b)[0]
            h_new[k], c_new[k] = _lstm_cell(gates, c[k], self.hidden)
            x = h_new[k]
        wt, b, m = self.out
        return _dense64(x, None, wt, b)[0][:, :m], h_new, c_new


def _extractor_layers(net64: Any) -> Layers:
    """The features extractor of this package's compact network as :class:`Layers` (no head, no outputs)."""
    import torch.nn as nn

    fe = net64.features_extractor

    def pairs(seq: Any, kind: type) -> tuple[tuple[Any, Any], ...]:
        return tuple((m.weight, m.bias) for m in seq if isinstance(m, kind))

    return Layers(
        pairs(fe.image_net, nn.Conv2d), pairs(fe.image_net, nn.Linear), pairs(fe.feature_net, nn.Linear), (), ()
    )


class _Dense:
    """A dense layer run in float64, with float32 copies for the worst case and the gradient (module docstring).

    ``rho_w``, ``rho_b``: the bound on its float64 rounding is ``max |x| rho_w + rho_b`` (float64's bound
    ``gamma64 (|W| |x| + |b|)`` for the sum, with ``|W| |x| <= (row sums of |W|) max |x|``, doubled for
    this bound's own rounding); ``inflate``: ``|W| e`` summed in float32 is an upper bound once
    multiplied by it.
    """

    def __init__(self, weight: Any, bias: Any) -> None:
        import torch as th

        self.w = weight.detach().to(th.float32).contiguous()  # the model's float32 weights, exactly
        self.b64 = bias.detach().to(th.float64).contiguous()
        n = self.w.shape[1]
        self.rho_w = (2 * gamma64(n + 1) * self.w.double().abs().sum(1)).numpy()
        self.rho_b = (2 * gamma64(n + 1) * self.b64.abs()).numpy()
        self.inflate = 1 + 2 * gamma(n)
        self.w32t, self.b64p, self.m = _dense_weights(self.w, self.b64)  # for _dense64


def _dense_weights(weight: Any, bias: Any) -> tuple[np.ndarray, np.ndarray, int]:
    """A dense layer for :func:`_dense64`: its weights input by input in float32 (they must be float32 numbers,
    as the model's are), its bias in float64, the outputs padded to a multiple of 64, and its number of outputs."""
    import torch as th

    w = weight.detach().to(device="cpu", dtype=th.float64).numpy()
    w32 = w.astype(np.float32)
    if not np.array_equal(w32.astype(np.float64), w):
        raise ValueError("the dense layer's weights are not float32 numbers")
    b = bias.detach().to(device="cpu", dtype=th.float64).numpy()
    return _pad_channels(w32.T, 64), _pad_channels(b, 64), int(w.shape[0])


def _channels_last_columns(w: np.ndarray, c3: int, h3: int, w3: int, c3p: int | None = None) -> np.ndarray:
    """The weights ``(outputs, c3 * h3 * w3 + rest)`` of a layer on torch's flattened conv3 output (channel,
    row, column), their first columns in the order of conv3's output channels last (row, column, channel),
    with zero columns for ``c3p - c3`` padding channels after each unit's ``c3`` (none by default)."""
    n3 = c3 * h3 * w3
    image = w[:, :n3].reshape(-1, c3, h3, w3).transpose(0, 2, 3, 1)
    image = np.pad(image, [(0, 0), (0, 0), (0, 0), (0, (c3p or c3) - c3)]).reshape(w.shape[0], -1)
    return np.ascontiguousarray(np.concatenate((image, w[:, n3:]), axis=1))


def _pad_channels(a: np.ndarray, lanes: int) -> np.ndarray:
    """``a`` with zero channels (last axis) added up to a multiple of ``lanes``, C-contiguous."""
    extra = -a.shape[-1] % lanes
    return np.ascontiguousarray(np.pad(a, [(0, 0)] * (a.ndim - 1) + [(0, extra)]) if extra else a)


def _out(n: int) -> int:
    return (n - 1) // 2 + 1  # a 3x3 convolution of stride 2, padding 1


def binary(images: np.ndarray) -> bool:
    """Whether ``images`` hold only 0 and 1 (what the lookups and the certificate need)."""
    if images.dtype == np.uint8 or images.dtype == np.bool_:
        return bool(images.max(initial=0) <= 1)
    return bool(np.isin(images, (0, 1)).all())


@njit(cache=True)
def _patterns(image, r, lit, triple, codes):  # pragma: no cover - compiled
    """Fill ``codes`` with conv1's window patterns of image ``r`` (bit ``3 dy + dx``: that pixel is lit).

    ``codes`` ``(2 h2 + 1, 2 w2 + 1)`` is framed by 512 (conv2's zero padding): conv2's unit
    ``(i, j)`` sums the patterns ``codes[2 i + dy, 2 j + dx]``. ``lit`` and ``triple`` are scratch.
    """
    h, w = image.shape[1], image.shape[2]
    w1 = triple.shape[1]
    h1 = (h - 1) // 2 + 1
    for y in range(h):
        for x in range(w):
            lit[y + 1, x + 1] = 1 if image[r, y, x] != 0 else 0
    for y in range(lit.shape[0]):
        for j in range(w1):
            triple[y, j] = lit[y, 2 * j] | (lit[y, 2 * j + 1] << 1) | (lit[y, 2 * j + 2] << 2)
    for i in range(h1):
        for j in range(w1):
            codes[i + 1, j + 1] = triple[2 * i, j] | (triple[2 * i + 1, j] << 3) | (triple[2 * i + 2, j] << 6)


@njit(cache=True)
def _pattern_buffers(h, w):  # pragma: no cover - compiled
    """Scratch for :func:`_patterns` on an ``h`` x ``w`` image: ``lit``, ``triple`` and ``codes``."""
    h1, w1 = (h - 1) // 2 + 1, (w - 1) // 2 + 1
    h2, w2 = (h1 - 1) // 2 + 1, (w1 - 1) // 2 + 1
    lit = np.zeros((2 * h1 + 1, 2 * w1 + 1), dtype=np.int64)  # the image with conv1's zero padding
    triple = np.empty((2 * h1 + 1, w1), dtype=np.int64)  # 3 bits: a window's row of pixels
    codes = np.full((2 * h2 + 1, 2 * w2 + 1), 512, dtype=np.int64)  # conv2's zero padding: 512
    return lit, triple, codes


@njit(cache=True)
def _dark(codes, i, j):  # pragma: no cover - compiled
    """Whether conv2's unit ``(i, j)`` sees no lit pixel (every pattern 0, or padding)."""
    for t in range(9):
        code = codes[2 * i + t // 3, 2 * j + t % 3]
        if code != 0 and code != 512:
            return False
    return True


@njit(cache=True)
def _conv12(image, table, scale, d0, base, dark, dark_pooled, slack, use_dark):  # pragma: no cover - compiled
    """:class:`Conv12Lookup` of ``image``: ``x2`` (rows, h2, w2, c2), the per-channel maxima of ``x2`` and
    ``e2`` over conv3's windows ``(2, rows, h3, w3, c2)``, and the last image's ``e2`` (h2, w2, c2).

    A unit adds to ``D0`` the differences of its taps whose pattern is neither 0 nor padding, in
    float32 (module docstring); ``e2`` is 0 where the side is certainly negative. With ``use_dark``
    a dark unit takes ``dark[:, i, j]`` (its ``x2`` and ``e2``) and a window of dark units
    ``dark_pooled[:, wi, wj]``, made once per image size (:func:`_dark_constants`). The channels go
    16 at a time (:mod:`experiments._simd`; ``c2`` is a multiple of 16: :class:`Conv12Lookup` pads),
    each lane the scalar arithmetic of one channel: 1.8x faster than the scalar loops (measured).
    """
    rows, h, w = image.shape
    h2, w2, c2 = d0.shape
    if c2 % 16 or table.shape[1] != c2:
        raise ValueError("the lookup's channels must be padded to a multiple of 16")
    h3, w3 = dark_pooled.shape[1], dark_pooled.shape[2]
    x2 = np.empty((rows, h2, w2, c2), dtype=np.float32)
    pooled = np.empty((2, rows, h3, w3, c2), dtype=np.float32)
    e2 = np.empty((h2, w2, c2), dtype=np.float32)
    lit, triple, codes = _pattern_buffers(h, w)
    isdark = np.empty((h2, w2), dtype=np.bool_)
    lit_rows = np.empty(9, dtype=np.int64)  # where a unit's lit taps' differences start in the table
    tab, d0f, basef = table.reshape(-1), d0.reshape(-1), base.reshape(-1)
    darkf, dpf = dark.reshape(-1), dark_pooled.reshape(-1)
    x2f, pf, e2f = x2.reshape(-1), pooled.reshape(-1), e2.reshape(-1)
    vscale, vslack, zero = splat(scale), splat(slack), splat(np.float32(0))
    units, windows = h2 * w2 * c2, h3 * w3 * c2
    for r in range(rows):
        _patterns(image, r, lit, triple, codes)
        for i in range(h2):
            for j in range(w2):
                n = 0
                for t in range(9):  # the lit taps listed first, without a branch per tap
                    code = codes[2 * i + t // 3, 2 * j + t % 3]
                    lit_rows[n] = (513 * t + code) * c2
                    n += (code != 0) & (code != 512)
                dk = use_dark and n == 0
                isdark[i, j] = dk
                u = (i * w2 + j) * c2
                for q in range(u, u + c2, 16):
                    if dk:
                        store(x2f, r * units + q, load(darkf, q))
                        store(e2f, q, load(darkf, units + q))
                    else:
                        v, size = load(d0f, q), zero
                        for k in range(n):
                            row = load(tab, lit_rows[k] + q - u)
                            v, size = add(v, row), add(size, vabs(row))
                        e = mul(add(mul(vscale, size), load(basef, q)), vslack)
                        store(x2f, r * units + q, relu(v))
                        store(e2f, q, zero_below(v, e))
        for wi in range(h3):
            for wj in range(w3):
                i0, i1, j0, j1 = max(2 * wi - 1, 0), min(2 * wi + 2, h2), max(2 * wj - 1, 0), min(2 * wj + 2, w2)
                alld = True
                for i in range(i0, i1):
                    for j in range(j0, j1):
                        alld = alld and isdark[i, j]
                wu = (wi * w3 + wj) * c2
                for q in range(0, c2, 16):
                    if alld:
                        mx, me = load(dpf, wu + q), load(dpf, windows + wu + q)
                    else:
                        mx = me = zero
                        for i in range(i0, i1):
                            for j in range(j0, j1):
                                u = (i * w2 + j) * c2 + q
                                mx, me = vmax(mx, load(x2f, r * units + u)), vmax(me, load(e2f, u))
                    store(pf, r * windows + wu + q, mx)
                    store(pf, (rows + r) * windows + wu + q, me)
    return x2, pooled, e2


@njit(cache=True)
def _conv3_32(x2, w3t, b3, c2):  # pragma: no cover - compiled
    """conv3 (3x3, stride 2, padding 1) of ``x2`` ``(rows, h2, w2, c2p)`` in float32, before its ReLU, channels
    last: ``(rows, h3, w3, c3)``; the first ``c2`` channels of ``x2`` are conv2's. ``w3t`` ``(3, 3, c2p, c3)``:
    the weights tap by tap, ``c3`` a multiple of 32 (:class:`GapCertificate` pads).

    Each output is its bias plus its 9 ``c2`` products in tap and channel order, in fused
    multiply-adds: a sum of products, as the bound on conv3 asks (module docstring). Four images go
    at a time, 32 outputs of each in two vectors, sharing the weights' loads (the last group
    repeats its last image, whose copies are not stored): a row's values do not depend on the rows
    beside it. 1.6x faster than torch's float32 convolution on these sizes (measured).
    """
    rows, h2, w2, c2p = x2.shape
    c3 = b3.shape[0]
    if c3 % 32 or c2 > c2p or w3t.shape != (3, 3, c2p, c3):
        raise ValueError("conv3's outputs must be padded to a multiple of 32, its weights (3, 3, c2p, c3)")
    h3, w3 = (h2 - 1) // 2 + 1, (w2 - 1) // 2 + 1
    out = np.empty((rows, h3, w3, c3), dtype=np.float32)
    wf, outf = w3t.reshape(-1), out.reshape(-1)
    for r0 in range(0, rows, 4):
        ra, rb, rc, rd = r0, min(r0 + 1, rows - 1), min(r0 + 2, rows - 1), min(r0 + 3, rows - 1)
        for i in range(h3):
            for j in range(w3):
                for g in range(0, c3, 32):
                    a0, a1 = load(b3, g), load(b3, g + 16)
                    b0, b1, c0, c1, d0, d1 = a0, a1, a0, a1, a0, a1
                    for dy in range(3):
                        y = 2 * i - 1 + dy
                        if y < 0 or y >= h2:
                            continue
                        for dx in range(3):
                            x = 2 * j - 1 + dx
                            if x < 0 or x >= w2:
                                continue
                            xa, xb, xc, xd = x2[ra, y, x], x2[rb, y, x], x2[rc, y, x], x2[rd, y, x]
                            tap = (3 * dy + dx) * c2p
                            for c in range(c2):
                                o = (tap + c) * c3 + g
                                w0, w1 = load(wf, o), load(wf, o + 16)
                                va, vb, vc, vd = splat(xa[c]), splat(xb[c]), splat(xc[c]), splat(xd[c])
                                a0, a1 = fma(va, w0, a0), fma(va, w1, a1)
                                b0, b1 = fma(vb, w0, b0), fma(vb, w1, b1)
                                c0, c1 = fma(vc, w0, c0), fma(vc, w1, c1)
                                d0, d1 = fma(vd, w0, d0), fma(vd, w1, d1)
                    o = ((r0 * h3 + i) * w3 + j) * c3 + g
                    step = h3 * w3 * c3
                    store(outf, o, a0)
                    store(outf, o + 16, a1)
                    if r0 + 1 < rows:
                        store(outf, o + step, b0)
                        store(outf, o + step + 16, b1)
                    if r0 + 2 < rows:
                        store(outf, o + 2 * step, c0)
                        store(outf, o + 2 * step + 16, c1)
                    if r0 + 3 < rows:
                        store(outf, o + 3 * step, d0)
                        store(outf, o + 3 * step + 16, d1)
    return out


@njit(cache=True)
def _dark_constants(d0, base, scale, slack, h, w, h3, w3):  # pragma: no cover - compiled
    """What :func:`_conv12` computes at the units and windows of a dark ``h`` x ``w`` image: ``x2`` and
    ``e2`` ``(2, h2, w2, c2)`` and the windows' maxima ``(2, h3, w3, c2)``."""
    h2, w2, c2 = d0.shape
    unused = np.zeros((9 * 513, c2), dtype=np.float32)  # a dark image adds no difference
    x2, pooled, e2 = _conv12(
        np.zeros((1, h, w), dtype=np.uint8), unused, scale, d0, base, np.zeros((2, h2, w2, c2), dtype=np.float32),
        np.zeros((2, h3, w3, c2), dtype=np.float32), slack, False,
    )  # fmt: skip
    dark = np.empty((2, h2, w2, c2), dtype=np.float32)
    dark[0], dark[1] = x2[0], e2
    return dark, pooled[:, 0].copy()


@njit(cache=True)
def _dark_sums(table, h, w):  # pragma: no cover - compiled
    """What :func:`_conv12_64` sums, in its order, at each conv2 unit whose window holds no lit pixel."""
    h1, w1 = (h - 1) // 2 + 1, (w - 1) // 2 + 1
    h2, w2 = (h1 - 1) // 2 + 1, (w1 - 1) // 2 + 1
    cc = table.shape[1]
    sums = np.empty((h2, w2, cc), dtype=table.dtype)
    for i in range(h2):
        for j in range(w2):
            acc = table[table.shape[0] - 1].copy()
            for t in range(9):
                y, x = 2 * i - 1 + t // 3, 2 * j - 1 + t % 3
                code = 0 if 0 <= y < h1 and 0 <= x < w1 else 512
                for c in range(cc):
                    acc[c] += table[513 * t + code, c]
            sums[i, j] = acc
    return sums


@njit(cache=True)
def _conv12_64(image, table, dark_sums):  # pragma: no cover - compiled
    """conv1 and conv2 with its ReLU by float64 lookup (:class:`Float64Lookup`): ``(rows, h2, w2, c2)``.

    Each unit is the bias row plus its 9 taps' rows, in tap order, 8 channels at a time (``c2`` a
    multiple of 8: :class:`Float64Lookup` pads); a dark unit takes its sum from ``dark_sums``.
    """
    rows, h, w = image.shape
    h1, w1 = (h - 1) // 2 + 1, (w - 1) // 2 + 1
    h2, w2 = (h1 - 1) // 2 + 1, (w1 - 1) // 2 + 1
    c2 = table.shape[1]
    if c2 % 8 or dark_sums.shape[2] != c2:
        raise ValueError("the table's channels must be padded to a multiple of 8")
    x2 = np.empty((rows, h2, w2, c2))
    lit, triple, codes = _pattern_buffers(h, w)
    taps = np.empty(9, dtype=np.int64)
    tab, darkf, x2f = table.reshape(-1), dark_sums.reshape(-1), x2.reshape(-1)
    bias, units = (table.shape[0] - 1) * c2, h2 * w2 * c2
    for r in range(rows):
        _patterns(image, r, lit, triple, codes)
        for i in range(h2):
            for j in range(w2):
                u = (i * w2 + j) * c2
                dark = _dark(codes, i, j)  # as in _conv12, in float64
                for t in range(9):
                    taps[t] = (513 * t + codes[2 * i + t // 3, 2 * j + t % 3]) * c2
                for q in range(0, c2, 8):
                    if dark:
                        v = load(darkf, u + q)
                    else:
                        v = load(tab, bias + q)
                        for t in range(9):
                            v = add(v, load(tab, taps[t] + q))
                    store(x2f, r * units + u + q, relu(v))
    return x2


def _lstm_cell(gates: np.ndarray, c: np.ndarray, hidden: int) -> tuple[np.ndarray, np.ndarray]:
    """An LSTM cell in float64 from its gates' pre-activations ``(rows, >= 4 hidden)`` (input, forget, cell and
    output gates, torch's order) and the cell state ``c`` ``(rows, hidden)``: the new ``(h, c)``, element by
    element (numpy's float64 exp and tanh)."""
    i, f, o = (1.0 / (1.0 + np.exp(-gates[:, k * hidden : (k + 1) * hidden])) for k in (0, 1, 3))
    c_new = f * c + i * np.tanh(gates[:, 2 * hidden : 3 * hidden])
    return o * np.tanh(c_new), c_new


@njit(cache=True)
def _conv3_64(x2, w3t, b3):  # pragma: no cover - compiled
    """conv3 (3x3, stride 2, padding 1) of ``x2`` ``(rows, h2, w2, c2)`` in float64, before its ReLU,
    channels last: ``(rows, h3, w3, c3)``. ``w3t`` ``(3, 3, c2, c3)``: the weights tap by tap, ``c3`` a
    multiple of 32 (:class:`Float64Lookup` pads). Each output is its bias plus its products in tap and
    channel order, one row at a time (whatever rows fly beside it), 32 outputs at a time in four
    vectors (:mod:`experiments._simd`); the zero inputs (about half of them, after conv2's ReLU) add
    nothing and are skipped: each unit of ``x2`` lists its nonzero channels first, without a branch
    per channel."""
    rows, h2, w2, c2 = x2.shape
    c3 = b3.shape[0]
    if c3 % 32 or w3t.shape != (3, 3, c2, c3):
        raise ValueError("conv3's outputs must be padded to a multiple of 32, its weights (3, 3, c2, c3)")
    h3, w3 = (h2 - 1) // 2 + 1, (w2 - 1) // 2 + 1
    out = np.empty((rows, h3, w3, c3))
    nonzero = np.empty((h2, w2, c2), dtype=np.int64)
    count = np.empty((h2, w2), dtype=np.int64)
    wf, outf = w3t.reshape(-1), out.reshape(-1)
    for r in range(rows):
        for y in range(h2):
            for x in range(w2):
                k = 0
                for c in range(c2):
                    nonzero[y, x, k] = c
                    k += x2[r, y, x, c] != 0.0
                count[y, x] = k
        for i in range(h3):
            for j in range(w3):
                for g in range(0, c3, 32):
                    a0, a1, a2, a3 = load(b3, g), load(b3, g + 8), load(b3, g + 16), load(b3, g + 24)
                    for dy in range(3):
                        y = 2 * i - 1 + dy
                        if y < 0 or y >= h2:
                            continue
                        for dx in range(3):
                            x = 2 * j - 1 + dx
                            if x < 0 or x >= w2:
                                continue
                            xv, channels, tap = x2[r, y, x], nonzero[y, x], (3 * dy + dx) * c2
                            for k in range(count[y, x]):
                                c = channels[k]
                                v, o = splat(xv[c]), (tap + c) * c3 + g
                                a0, a1 = add(a0, mul(v, load(wf, o))), add(a1, mul(v, load(wf, o + 8)))
                                a2, a3 = add(a2, mul(v, load(wf, o + 16))), add(a3, mul(v, load(wf, o + 24)))
                    o = ((r * h3 + i) * w3 + j) * c3 + g
                    store(outf, o, a0)
                    store(outf, o + 8, a1)
                    store(outf, o + 16, a2)
                    store(outf, o + 24, a3)
    return out


@njit(inline="always")
def _products(x, e, at, inputs, count, wt, w_at, m, g, bias, b_at, y, ep, out_at):  # pragma: no cover - compiled
    """Outputs ``g`` to ``g + 64`` of one row of a dense layer (:func:`_dense64`, :func:`_dense_row`): ``y = b + W x``
    in float64 and, with ``e``, ``|W| e`` in float32, over the ``count`` inputs listed in ``inputs``.

    The row's inputs start at ``x[at]`` (and ``e[at]``), the weights ``(n, m)`` input by input at
    ``wt[w_at]``, the bias at ``bias[b_at]``; the outputs go to ``y[out_at + g]`` and ``ep[out_at + g]``.
    Each output adds its products to the bias in input order in fused multiply-adds, 64 at a time in
    vectors (:mod:`experiments._simd`); the float32 weights widen exactly.
    """
    y0, y1, y2, y3 = (
        load(bias, b_at + g),
        load(bias, b_at + g + 8),
        load(bias, b_at + g + 16),
        load(bias, b_at + g + 24),
    )
    y4, y5 = load(bias, b_at + g + 32), load(bias, b_at + g + 40)
    y6, y7 = load(bias, b_at + g + 48), load(bias, b_at + g + 56)
    s0 = s1 = s2 = s3 = splat(np.float32(0))
    for t in range(count):
        j = inputs[t]
        xv, o = splat(x[at + j]), w_at + j * m + g
        w0, w1, w2, w3 = load(wt, o), load(wt, o + 16), load(wt, o + 32), load(wt, o + 48)
        y0, y1 = fma(xv, widen_lo(w0), y0), fma(xv, widen_hi(w0), y1)
        y2, y3 = fma(xv, widen_lo(w1), y2), fma(xv, widen_hi(w1), y3)
        y4, y5 = fma(xv, widen_lo(w2), y4), fma(xv, widen_hi(w2), y5)
        y6, y7 = fma(xv, widen_lo(w3), y6), fma(xv, widen_hi(w3), y7)
        if e is not None:
            ev = splat(e[at + j])
            s0, s1 = fma(ev, vabs(w0), s0), fma(ev, vabs(w1), s1)
            s2, s3 = fma(ev, vabs(w2), s2), fma(ev, vabs(w3), s3)
    o = out_at + g
    store(y, o, y0)
    store(y, o + 8, y1)
    store(y, o + 16, y2)
    store(y, o + 24, y3)
    store(y, o + 32, y4)
    store(y, o + 40, y5)
    store(y, o + 48, y6)
    store(y, o + 56, y7)
    if e is not None:
        store(ep, o, s0)
        store(ep, o + 16, s1)
        store(ep, o + 32, s2)
        store(ep, o + 48, s3)


@njit(cache=True)
def _dense64(x, e, w32t, b):  # pragma: no cover - compiled
    """A dense layer in float64, ``y = b + W x``, and with ``e`` its worst case ``|W| e`` in float32, row by row.

    ``x`` (rows, n) float64, ``e`` (rows, n) float32 (the inputs' worst case) or None, ``w32t``
    (n, m) float32: the weights input by input (float32 numbers: the model's), ``m`` a multiple of
    64; ``b`` (m,) float64. Each output adds its products to the bias in input order in fused
    multiply-adds, 64 outputs at a time in vectors (:mod:`experiments._simd`; the float32 weights
    widen exactly, half the bytes to read of float64 ones: 1.4x faster), skipping the inputs where
    ``x`` (and ``e``) are 0 (after a ReLU, about half): a row's values do not depend on the rows
    beside it, and both are sums of products in some order, as the bounds of :class:`_Dense` allow.
    Returns ``y`` and ``|W| e`` (empty without ``e``).
    """
    rows, n = x.shape
    m = b.shape[0]
    if m % 64 or w32t.shape != (n, m) or (e is not None and e.shape != x.shape):
        raise ValueError("the dense layer's outputs must be padded to a multiple of 64")
    y = np.empty((rows, m))
    ep = np.empty((rows if e is not None else 0, m), dtype=np.float32)
    xf, wf, yf, epf = np.ascontiguousarray(x).reshape(-1), w32t.reshape(-1), y.reshape(-1), ep.reshape(-1)
    inputs = np.empty(n, dtype=np.int64)
    if e is None:
        for r in range(rows):
            count = 0
            for j in range(n):
                inputs[count] = j
                count += x[r, j] != 0.0
            for g in range(0, m, 64):
                _products(xf, None, r * n, inputs, count, wf, 0, m, g, b, 0, yf, epf, r * m)
    else:
        ef = np.ascontiguousarray(e).reshape(-1)
        for r in range(rows):
            count = 0
            for j in range(n):
                inputs[count] = j
                count += (x[r, j] != 0.0) | (e[r, j] != 0)
            for g in range(0, m, 64):
                _products(xf, ef, r * n, inputs, count, wf, 0, m, g, b, 0, yf, epf, r * m)
    return y, ep


def _pack_tail(
    image_fc: list[_Dense],
    feature_fc: list[_Dense],
    head: list[_Dense],
    n3: int,
    n_features: int,
    b3abs: np.ndarray,
    scalars: tuple[float, ...],
    wd: np.ndarray,
    wd32: np.ndarray,
    wsize: np.ndarray,
) -> tuple:
    """The arguments of :func:`_tail` after its first four: the dense layers' arrays one after another and where
    each layer reads and writes in a row's scratch.

    A row's scratch holds conv3's output (``n3``), the features, each layer's output, and the two branches'
    outputs side by side (where the head's first layer reads them); its gradient sits at the same places.
    """
    layers = [*image_fc, *feature_fc, *head]
    n_img = image_fc[-1].m if image_fc else n3
    n_cat = n_img + (feature_fc[-1].m if feature_fc else n_features)
    size = 0

    def region(n: int) -> int:
        nonlocal size
        at, size = size, size + n + (-n % 64)
        return at

    cat = region(n_cat)
    x3_at = region(n3) if image_fc else cat
    f_at = region(n_features) if feature_fc else cat + n_img
    meta = np.zeros((len(layers), 10), dtype=np.int64)  # n, m, mp, n64, weights, back weights, bias, rho, in, out
    wt, wb, bias, rho, at = [], [], [], [], [0, 0, 0, 0]
    for k, layer in enumerate(layers):
        m, (mp, n) = layer.m, layer.w32t.shape[1::-1]
        n64 = n + (-n % 64)
        if k < len(image_fc):
            src = x3_at if k == 0 else meta[k - 1, 9]
            dst = cat if k == len(image_fc) - 1 else region(mp)
        elif k < len(image_fc) + len(feature_fc):
            src = f_at if k == len(image_fc) else meta[k - 1, 9]
            dst = cat + n_img if k == len(layers) - len(head) - 1 else region(mp)
        else:
            src = cat if k == len(layers) - len(head) else meta[k - 1, 9]
            dst = region(mp)
        meta[k] = n, m, mp, n64, *at, src, dst
        wt.append(layer.w32t.reshape(-1))
        wb.append(_pad_channels(layer.w.numpy(), 64).reshape(-1))
        bias.append(layer.b64p)
        rho.append(np.concatenate((layer.rho_w, layer.rho_b)))
        at = [at[0] + n * mp, at[1] + m * n64, at[2] + mp, at[3] + 2 * m]
    counts = np.array([len(image_fc), len(feature_fc), len(head), x3_at, f_at, n3, n_features, size])
    return (
        np.ascontiguousarray(b3abs, dtype=np.float64), np.concatenate(wt), np.concatenate(wb), np.concatenate(bias),
        np.concatenate(rho), np.array([layer.inflate for layer in layers]), meta, counts, np.array(scalars),
        np.ascontiguousarray(wd, dtype=np.float64), np.ascontiguousarray(wd32), np.abs(wd), np.ascontiguousarray(wsize),
    )  # fmt: skip


@njit(cache=True)
def _tail(  # pragma: no cover - compiled
    y3, pooled, features, s3t, b3abs, wt, wb, bias, rho, inflate, meta, counts, scalars, wd, wd32, wdabs, wsize
):
    """conv3's ReLU and worst case, the dense layers, the gap and its bound (module docstring), row by row.

    ``y3`` ``(rows, h3, w3, c3p)``: conv3 before its ReLU (:func:`_conv3_32`); ``pooled`` ``(2, rows, h3, w3,
    c2p)``: the per-channel maxima of ``x2`` and ``e2`` over its windows (:func:`_conv12`); ``features``
    ``(rows, nf)`` float64; ``s3t`` ``(c2p, c3p)``: ``|W3|`` summed over its taps; the rest from
    :func:`_pack_tail`. Each row runs through every layer and back in a scratch of a few kB, its values its own:
    conv3's ``|W3| x2`` and ``|W3| e2`` from the window maxima (float32 sums of nonnegative products, inflated
    for their rounding), each dense layer as :func:`_dense_row`, the gradient back through the certain
    sides in float32 (:func:`_back_row`). Returns ``(gap, bound)``.
    """
    rows, h3, w3, c3p = y3.shape
    c2p = pooled.shape[4]
    n_image, n_feature, n_head, x3_at, f_at = counts[0], counts[1], counts[2], counts[3], counts[4]
    n3, nf, size = counts[5], counts[6], counts[7]
    g3, slack, bd, bsize, second_order = scalars[0], scalars[1], scalars[2], scalars[3], scalars[4]
    n_layers = n_image + n_feature + n_head
    if s3t.shape != (c2p, c3p) or features.shape != (rows, nf) or n3 != h3 * w3 * c3p or c3p % 32 or c2p % 2:
        raise ValueError("the tail's inputs do not fit its layers")
    widest = 16
    for k in range(n_layers):
        widest = max(widest, meta[k, 0], meta[k, 2])
    x = np.zeros(size + 64)
    e = np.zeros(size + 64, dtype=np.float32)
    grad = np.zeros(size + 64, dtype=np.float32)
    y, ep = np.empty(widest), np.empty(widest, dtype=np.float32)
    pos, cost = np.empty((n_layers, widest), dtype=np.float32), np.empty((n_layers, widest))
    inputs, at = np.empty(widest, dtype=np.int64), np.empty(widest, dtype=np.int64)
    kept = np.empty(widest, dtype=np.float32)
    lanes = np.empty(8)
    gap, bound = np.empty(rows), np.empty(rows)
    s3f, y3f, pf = s3t.reshape(-1), y3.reshape(-1), pooled.reshape(-1)
    zero, zero64 = splat(np.float32(0)), splat(0.0)
    vslack, vg3, up = splat(slack), splat(g3), splat(1 + 2.0**-22)
    windows = h3 * w3
    for r in range(rows):
        top = zero64
        for wu in range(windows):
            at_x, at_e = (r * windows + wu) * c2p, ((rows + r) * windows + wu) * c2p
            for g in range(0, c3p, 32):
                # |W3| x2 and |W3| e2: the even and the odd channels apart, added at the end
                a0 = a1 = b0 = b1 = c0 = c1 = d0 = d1 = zero
                for c in range(0, c2p, 2):
                    o = c * c3p + g
                    w0, w1, v0, v1 = load(s3f, o), load(s3f, o + 16), load(s3f, o + c3p), load(s3f, o + c3p + 16)
                    xa, xb, ea, eb = (
                        splat(pf[at_x + c]),
                        splat(pf[at_x + c + 1]),
                        splat(pf[at_e + c]),
                        splat(pf[at_e + c + 1]),
                    )
                    a0, a1, b0, b1 = fma(xa, w0, a0), fma(xa, w1, a1), fma(xb, v0, b0), fma(xb, v1, b1)
                    c0, c1, d0, d1 = fma(ea, w0, c0), fma(ea, w1, c1), fma(eb, v0, d0), fma(eb, v1, d1)
                for h in range(2):
                    s0, s1 = (add(a0, b0), add(c0, d0)) if h == 0 else (add(a1, b1), add(c1, d1))
                    q = wu * c3p + g + 16 * h
                    v = load(y3f, r * windows * c3p + q)
                    lo, hi = widen_lo(v), widen_hi(v)
                    # bound = |W3| e2 slack + g3 (|W3| x2 + |b3|); the output 0 and its bound 0 where certainly negative
                    bl = add(mul(widen_lo(s1), vslack), mul(vg3, add(widen_lo(s0), load(b3abs, g + 16 * h))))
                    bh = add(mul(widen_hi(s1), vslack), mul(vg3, add(widen_hi(s0), load(b3abs, g + 16 * h + 8))))
                    xl, xh = relu(lo), relu(hi)
                    store(x, x3_at + q, xl)
                    store(x, x3_at + q + 8, xh)
                    top = vmax(top, vmax(xl, xh))
                    store(e, x3_at + q, narrow(mul(zero_below(lo, bl), up), mul(zero_below(hi, bh), up)))  # rounded up
        store(lanes, 0, top)
        xmax = 0.0
        for k in range(8):
            xmax = max(xmax, lanes[k])
        fmax = 0.0
        for j in range(nf):
            x[f_at + j], e[f_at + j] = features[r, j], 0.0  # exact
            fmax = max(fmax, abs(features[r, j]))
        img_max = 0.0
        for k in range(n_layers):
            if k == n_image:  # the image branch's end: the feature branch starts on the exact features
                img_max, xmax = xmax, fmax
            if k == n_image + n_feature:  # the head reads both branches
                xmax = max(img_max, xmax)
            xmax = _dense_row(x, e, xmax, meta[k], wt, bias, rho, inflate[k], y, ep, pos[k], cost[k], inputs)  # fmt: skip
        out, m = meta[n_layers - 1, 9], meta[n_layers - 1, 1]
        g_sum, worst, sz = 0.0, 0.0, 0.0
        for j in range(m):
            g_sum += x[out + j] * wd[j]
            worst += np.float64(e[out + j]) * wdabs[j]
            sz += x[out + j] * wsize[j]
            grad[out + j] = wd32[j]
        total = 0.0
        for k in range(n_layers - 1, -1, -1):  # the head, the feature branch (exact below its first layer), the image
            total += _back_row(grad, meta[k], wb, pos[k], cost[k], not (n_feature and k == n_image), kept, at)
        acc0 = acc1 = zero64  # conv3's output, off by at most its worst case
        for k in range(0, n3, 16):
            gk, ek = vabs(load(grad, x3_at + k)), load(e, x3_at + k)
            acc0, acc1 = fma(widen_lo(gk), widen_lo(ek), acc0), fma(widen_hi(gk), widen_hi(ek), acc1)
        store(lanes, 0, add(acc0, acc1))
        for k in range(8):
            total += lanes[k]
        gap[r] = g_sum + bd
        bound[r] = total * (1 + 1e-3) + second_order * worst + 1e-12 * (sz + bsize) + 1e-20
    return gap, bound


@njit(cache=True)
def _dense_row(x, e, xmax, meta, wt, bias, rho, inflate, y, ep, pos, cost, inputs):  # pragma: no cover
    """One row through one dense layer of :func:`_tail`, in place in its scratch; returns the largest output.

    ``y = b + W x`` in float64 and ``|W| e`` in float32 (:func:`_products`), the inputs where ``x`` and ``e``
    are 0 skipped (exact inputs have ``e`` 0). Then the ReLU: the
    rounding ``rho = max |x| rho_w + rho_b``, the worst case ``pre = rho + |W| e`` (inflated for its
    float32 sum), and for the gradient each output's certain positive side ``pos`` and cost (``rho``
    where certainly positive, ``pre`` where uncertain, 0 where certainly negative). Writes the outputs
    and their worst case (rounded up; 0 where certainly negative) where the layer writes.
    """
    n, m, mp, wt_at, b_at, r_at, src, dst = meta[0], meta[1], meta[2], meta[4], meta[6], meta[7], meta[8], meta[9]
    count = 0
    for j in range(n):
        inputs[count] = j
        count += (x[src + j] != 0.0) | (e[src + j] != 0)
    for g in range(0, mp, 64):
        _products(x, e, src, inputs, count, wt, wt_at, mp, g, bias, b_at, y, ep, 0)
    top = 0.0
    for j in range(m):
        rh = xmax * rho[r_at + j] + rho[r_at + m + j]
        pre = rh + np.float64(ep[j]) * inflate  # rho itself where the inputs are exact (their e is 0)
        v = y[j]
        if v > pre:
            out, pos[j], cost[j] = v, 1.0, rh
        elif v >= -pre:
            out, pos[j], cost[j] = max(v, 0.0), 0.0, pre
        else:
            out, pos[j], cost[j] = 0.0, 0.0, 0.0
        x[dst + j] = out
        e[dst + j] = np.float32(pre * (1 + 2.0**-22)) if v >= -pre else np.float32(0)
        top = out if out > top else top
    return top


@njit(cache=True)
def _back_row(grad, meta, wb, pos, cost, further, kept, at):  # pragma: no cover - compiled
    """The gradient of one row back through one dense layer's certain sides (:func:`_tail`), in float32, from
    where the layer writes to where it reads (``further``); returns ``|grad| . cost`` (float64).

    Each input's gradient adds the products of the certain sides' gradients and its weights, in the
    sides' order, in fused multiply-adds, 64 inputs at a time (``kept`` and ``at`` are scratch).
    """
    m, n64, wb_at, src, dst = meta[1], meta[3], meta[5], meta[8], meta[9]
    count, sa, sb, sc, sd = 0, 0.0, 0.0, 0.0, 0.0
    for j in range(m):
        g = grad[dst + j]
        kept[count], at[count] = g * pos[j], wb_at + j * n64
        count += pos[j] != 0 and g != 0
    for j in range(0, m - 3, 4):  # four sums apart (no chain of m dependent additions)
        sa += abs(np.float64(grad[dst + j])) * cost[j]
        sb += abs(np.float64(grad[dst + j + 1])) * cost[j + 1]
        sc += abs(np.float64(grad[dst + j + 2])) * cost[j + 2]
        sd += abs(np.float64(grad[dst + j + 3])) * cost[j + 3]
    for j in range(m - m % 4, m):
        sa += abs(np.float64(grad[dst + j])) * cost[j]
    s = (sa + sb) + (sc + sd)
    if further:
        zero = splat(np.float32(0))
        for i in range(0, n64, 64):
            a0 = a1 = a2 = a3 = zero
            for t in range(count):
                v, o = splat(kept[t]), at[t] + i
                a0, a1 = fma(v, load(wb, o), a0), fma(v, load(wb, o + 16), a1)
                a2, a3 = fma(v, load(wb, o + 32), a2), fma(v, load(wb, o + 48), a3)
            store(grad, src + i, a0)
            store(grad, src + i + 16, a1)
            store(grad, src + i + 32, a2)
            store(grad, src + i + 48, a3)
    return s


__all__ = [
    "MARGIN",
    "Float64Lookup",
    "RecurrentFloat64",
    "GapCertificate",
    "binary",
    "Conv12Lookup",
    "conv12_table",
    "gamma",
    "gamma64",
    "unsupported",
    "unsupported_image_branch",
]
