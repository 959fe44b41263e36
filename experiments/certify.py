"""Greedy actions from float32 arithmetic, proven to be the ones float64 gives.

Validation flies a model greedily on float64 Q-values
(:class:`~experiments.lockstep.ModelPolicy`) because a float32 argmax at a
near-tie flips between CPUs. float64 costs 4-5x float32 on these small
convolutions (``benchmarks/certify_float32.py``). :class:`GapCertificate`
evaluates the compact network in float32, together with a rigorous bound on
how far the float32 *gap* between the two actions' Q-values can lie from the
exact one. Where the gap is larger than its bound, its sign is the sign of the
exact gap, and so the action float64 picks. (float64 is itself within ~1e-13
relative of exact, the premise the float64 path already rests on.) Only the
other rows, 2-4 % of them, are evaluated again in float64.

The bound
---------
``u = 2**-24`` and ``gamma_n = n u / (1 - n u)``. A dot product of n terms
plus a bias, summed in float32 in any order, with or without FMA, lies within
``gamma_{n+2} (|W| |x| + |b|)`` of its exact value computed on the same
(computed) inputs: this layer's *local* rounding ``r``. ReLU is exact and
1-Lipschitz. Two bounds are carried through the network:

* the worst case ``e`` of every unit: ``|W| e_in + r``, with the sums over a
  convolution's window bounded from the window's per-channel maxima (pooled),
  and zero after a ReLU whose input is below ``-e``;
* the *side* of every ReLU: a float32 pre-activation ``y`` with ``|y| > e``
  has the exact pre-activation's sign. Where every side is certain the
  network is linear between the float32 point and the exact one, so the
  gap's error is ``sum_l G_l . delta_l``, with ``G_l`` the gap's gradient
  with respect to layer l's pre-activation (signed, through the certain
  sides) and ``|delta_l| <= r_l``. A unit of uncertain side is cut from the
  gradient and adds ``|G| e`` instead (its output is off by at most ``e``).

So ``|g32 - g| <= sum_l |G_l| . r_l + sum_uncertain |G| e``. Before the
third convolution the local terms are not separated: the second
convolution's ``e`` (everything up to it) enters with the gradient at its
output. The first convolution acts on a 0/1 image, so its output takes one
of 512 values per channel (a lookup table) and its bound depends only on
whether a window holds a lit pixel. The gradient is computed in float32; its
own error is second order, at most ``9 gamma_300`` times the worst case of the
gap, which is added with a factor 1e-3. The sum gets a factor 1 + 1e-3 for
its own rounding (positive terms), 1e-12 of the gap's size covers its float64
last layer and 1e-20 float32 underflow. A row is certified when
``|g32| > MARGIN * bound``; :data:`MARGIN` = 2 leaves room for what the
argument does not see.

float32 products and convolutions must be IEEE float32: the certificate
refuses every row when torch may use lower-precision kernels for them
(``torch.set_float32_matmul_precision`` other than ``"highest"``, or a
oneDNN ``fp32_precision`` other than ``"ieee"``), and when torch would run
the convolutions with another backend than oneDNN (whose direct algorithm
torch asks for) or im2col and a matrix product: both are plain sums of
products; Winograd or FFT kernels are not.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numba import njit

#: A row is certified when its float32 gap exceeds MARGIN times the bound (module docstring).
MARGIN = 2.0
_U = 2.0**-24


def gamma(n: int) -> float:
    """``n u / (1 - n u)`` for float32's unit roundoff u = 2**-24: the relative bound of an n-term sum."""
    return n * _U / (1.0 - n * _U)


def unsupported(net64: Any, n_actions: int) -> str | None:
    """Why :class:`GapCertificate` cannot run ``net64`` (a float64 compact Q-network), or None if it can."""
    import torch.nn as nn

    if n_actions != 2:
        return f"{n_actions} actions (the certificate is for two)"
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
    return None


class GapCertificate:
    """float32 gap ``Q0 - Q1`` of every row and a rigorous bound on its error (module docstring).

    Parameters
    ----------
    net64 : SwarmQNetwork
        The float64 copy :func:`experiments.lockstep.float64_q_network` makes (its weights are the
        model's float32 ones, exactly); :func:`unsupported` must return None for it.
    """

    def __init__(self, net64: Any) -> None:
        import torch as th
        import torch.nn as nn

        reason = unsupported(net64, int(net64.q_net[-1].out_features))
        if reason is not None:
            raise ValueError(f"GapCertificate cannot run {reason}")

        def f32(t: Any) -> Any:
            return t.detach().to(th.float32).contiguous()

        fe = net64.features_extractor
        (w1, b1), (w2, b2), (w3, b3) = [(f32(m.weight), f32(m.bias)) for m in fe.image_net if isinstance(m, nn.Conv2d)]
        self.w2, self.b2, self.w3, self.b3 = w2, b2, w3, b3

        def dense_layer(m: Any) -> tuple[Any, Any, Any, Any]:  # weight, bias and their absolute values
            w, b = f32(m.weight), f32(m.bias)
            return w, b, w.abs(), b.abs()

        self.image_fc = [dense_layer(m) for m in fe.image_net if isinstance(m, nn.Linear)]
        self.feature_fc = [dense_layer(m) for m in fe.feature_net if isinstance(m, nn.Linear)]
        *hidden, out = [m for m in net64.q_net if isinstance(m, nn.Linear)]
        self.head = [dense_layer(m) for m in hidden]
        self.wd = (out.weight[0] - out.weight[1]).detach().to(th.float64)  # exact: two float32 apart
        self.bd = float(out.bias[0] - out.bias[1])
        self.wd32 = self.wd.to(th.float32)
        g1, g2, self.g3 = (gamma(w[0].numel() + 2) for w in (w1, w2, w3))

        # conv1 on a 0/1 image: the post-ReLU output for each of the 512 windows, summed in float32
        weights = w1.reshape(w1.shape[0], 9).numpy()
        codes = np.arange(512)[:, None] >> np.arange(9)[None, :] & 1  # (512, 9): bit k = tap k lit
        lut = np.broadcast_to(b1.numpy(), (512, w1.shape[0])).copy()
        for k in range(9):
            lut += np.where(codes[:, k : k + 1] == 1, weights[:, k][None, :], np.float32(0))
        self.lut = np.ascontiguousarray(np.maximum(lut, 0), dtype=np.float32)
        # conv2's worst case e2 per channel, with and without a lit pixel in its 7x7 image window: the pooled
        # |W2| (e1 + gamma2 x1) + gamma2 |b2|, e1 and x1 bounded per channel (dark: x1 = relu(b1) exactly)
        abs1 = w1.abs().sum((1, 2, 3))
        v_lit = g1 * (abs1 + b1.abs()) + g2 * th.relu(w1.clamp(min=0).sum((1, 2, 3)) + b1) * (1 + g1)
        v_dark = g2 * th.relu(b1)  # a dark window sums exact zeros: conv1 gives b1 exactly
        s2 = w2.abs().sum((2, 3)).to(th.float64)
        self.e2_dark = (s2 @ v_dark.double() + g2 * b2.abs().double()).float().numpy()
        self.e2_lit = (s2 @ th.maximum(v_lit, v_dark).double() + g2 * b2.abs().double()).float().numpy()
        self.s3t = w3.abs().sum((2, 3)).T.contiguous()  # (in, out)
        self.b3abs = b3.abs()
        # (out, (dy, dx, in)), stored transposed: MKL multiplies by it faster so (measured)
        self.w3cols_t = w3.permute(0, 2, 3, 1).reshape(w3.shape[0], -1).T.contiguous()
        self._backends: dict[tuple[int, ...], bool] = {}  # per image batch shape: are the convolutions plain sums?
        self._fc_for: dict[tuple[int, int], Any] = {}  # the image FC's first layer, channels last, per (h3, w3)
        self.rows_seen = 0
        self.rows_certified = 0

    def __call__(self, images: np.ndarray, features: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(gap, bound)``, float64 ``(rows,)``: a row's action is proven where ``|gap| > MARGIN * bound``.

        ``images`` ``(rows, 1, H, W)`` must hold only 0 and 1 (else every bound is infinite).
        """
        import torch as th
        import torch.nn.functional as F

        rows = len(images)
        if not _strict_float32() or not _binary(images) or not self._plain_convolutions(images.shape):
            return np.zeros(rows), np.full(rows, np.inf)
        image = np.ascontiguousarray(images.reshape(rows, images.shape[-2], images.shape[-1]), dtype=np.uint8)
        h1, w1 = _out(image.shape[1]), _out(image.shape[2])
        h2, w2 = _out(h1), _out(w1)
        h3, w3 = _out(h2), _out(w2)
        c2, c3 = self.w2.shape[0], self.w3.shape[0]

        # channels last throughout: (rows, row, column, channel)
        x1, lit1 = _conv1_lut(image, self.lut, h1, w1)
        y2 = F.conv2d(th.from_numpy(x1).permute(0, 3, 1, 2), self.w2, self.b2, 2, 1).permute(0, 2, 3, 1).contiguous()
        x2, e2 = _conv2_side(y2.numpy(), lit1, self.e2_dark, self.e2_lit)
        y3 = F.conv2d(th.from_numpy(x2).permute(0, 3, 1, 2), self.w3, self.b3, 2, 1).permute(0, 2, 3, 1).contiguous()
        px, pe = _pool3(x2, e2, h3, w3)
        r3 = self.g3 * (th.from_numpy(px).reshape(-1, c2) @ self.s3t + self.b3abs)
        e3 = th.from_numpy(pe).reshape(-1, c2) @ self.s3t + r3
        x3, e3m, pos3, unc3 = _conv3_side(y3.numpy().reshape(rows, -1), e3.numpy().reshape(rows, -1))
        r3 = r3.numpy().reshape(rows, -1)
        e3 = e3.numpy().reshape(rows, -1)

        tape: list[tuple[Any, Any, Any, Any, Any]] = []

        def dense(x: Any, e: Any, w: Any, b: Any, wabs: Any, babs: Any) -> tuple[Any, Any]:
            y = F.linear(x, w, b)
            if e is None:
                r = gamma(w.shape[1] + 2) * (F.linear(x.abs(), wabs) + babs)
                pre = r
            else:  # |W| |x| and |W| e in one product
                both = F.linear(th.cat((x.abs(), e)), wabs)
                r = gamma(w.shape[1] + 2) * (both[:rows] + babs)
                pre = r + both[rows:]
            pos, unc = y > pre, y.abs() <= pre
            tape.append((w, r, pre, pos, unc))
            return y.relu(), pre * (pos | unc)

        x, e = th.from_numpy(x3), th.from_numpy(e3m)
        for k, layer in enumerate(self.image_fc):
            x, e = dense(x, e, *(self._image_fc_first(c3, h3, w3) if k == 0 else layer))
        n_image = x.shape[1]
        f, ef = th.from_numpy(np.ascontiguousarray(features, dtype=np.float32)), None
        for layer in self.feature_fc:
            f, ef = dense(f, ef, *layer)
        x, e = th.cat((x, f), 1), th.cat((e, ef), 1)
        for layer in self.head:
            x, e = dense(x, e, *layer)
        x64 = x.double()
        gap = (x64 @ self.wd + self.bd).numpy()
        worst = (e.double() @ self.wd.abs()).numpy()
        size = (x64 @ self.wd.abs()).numpy() + abs(self.bd)

        total = th.zeros(rows)

        def back(grad: Any, entry: tuple[Any, Any, Any, Any, Any]) -> Any:
            nonlocal total
            w, r, pre, pos, unc = entry
            kept = grad * pos
            total = total + (grad.abs() * unc * pre).sum(1) + (kept.abs() * r).sum(1)
            return kept @ w

        n_dense_image, n_feature = len(self.image_fc), len(self.feature_fc)
        grad = self.wd32.expand(rows, -1)
        for entry in reversed(tape[n_dense_image + n_feature :]):
            grad = back(grad, entry)
        gi, gf = grad[:, :n_image], grad[:, n_image:]
        for entry in reversed(tape[n_dense_image : n_dense_image + n_feature]):
            gf = back(gf, entry)
        for entry in reversed(tape[:n_dense_image]):
            gi = back(gi, entry)
        g3, total3 = _conv3_back(np.ascontiguousarray(gi.numpy()), pos3, unc3, e3, r3)
        cols = (th.from_numpy(g3).reshape(-1, c3) @ self.w3cols_t.T).numpy()  # (rows * h3 * w3, (dy, dx, c2))
        total2 = _fold_dot(cols.reshape(rows, h3, w3, 3, 3, c2), e2)
        bound = (total.double().numpy() + total3 + total2) * (1 + 1e-3) + 1e-3 * worst + 1e-12 * size + 1e-20
        self.rows_seen += rows
        self.rows_certified += int(np.count_nonzero(np.abs(gap) > MARGIN * bound))
        return gap, bound

    def _plain_convolutions(self, shape: tuple[int, ...]) -> bool:
        """Whether torch runs conv2 and conv3 on ``shape``'s images as sums of products (module docstring)."""
        import torch as th

        key = tuple(shape)
        if key not in self._backends:
            rows, h, w = shape[0], _out(_out(shape[-2])), _out(_out(shape[-1]))
            plain = True
            for weight, bias, size in (
                (self.w2, self.b2, (_out(shape[-2]), _out(shape[-1]))),
                (self.w3, self.b3, (h, w)),
            ):
                x = th.empty((rows, weight.shape[1], *size)).contiguous(memory_format=th.channels_last)
                try:
                    backend = th._C._select_conv_backend(
                        x, weight, bias, [2, 2], [1, 1], [1, 1], False, [0, 0], 1, None
                    )
                except (AttributeError, RuntimeError, TypeError):  # a torch without this query: assume nothing
                    plain = False
                    break
                plain = plain and backend in (th._C._ConvBackend.Mkldnn, th._C._ConvBackend.Slow2d)
            self._backends[key] = plain
        return self._backends[key]

    def _image_fc_first(self, c3: int, h3: int, w3: int) -> tuple[Any, Any, Any, Any]:
        """The image FC's first layer with its weight's columns channels last (torch flattens channel, row, column)."""
        key = (h3, w3)
        if key not in self._fc_for:
            w, b, _, babs = self.image_fc[0]
            if w.shape[1] != c3 * h3 * w3:
                raise ValueError(f"the image FC takes {w.shape[1]} inputs, conv3 gives {c3} x {h3} x {w3}")
            w = w.reshape(-1, c3, h3, w3).permute(0, 2, 3, 1).reshape(w.shape[0], -1).contiguous()
            self._fc_for[key] = (w, b, w.abs(), babs)
        return self._fc_for[key]


def _out(n: int) -> int:
    return (n - 1) // 2 + 1  # a 3x3 convolution of stride 2, padding 1


def _strict_float32() -> bool:
    """Whether torch multiplies and convolves float32 as IEEE float32 (no bfloat16 or TF32 shortcuts allowed)."""
    import torch as th

    if th.get_float32_matmul_precision() != "highest":
        return False
    settings = [getattr(th.backends, "fp32_precision", None)]
    mkldnn = getattr(th.backends, "mkldnn", None)
    settings += [getattr(mkldnn, "fp32_precision", None)]
    settings += [getattr(getattr(mkldnn, k, None), "fp32_precision", None) for k in ("conv", "matmul")]
    return all(value in (None, "none", "ieee") for value in settings)


def _binary(images: np.ndarray) -> bool:
    if images.dtype == np.uint8 or images.dtype == np.bool_:
        return bool(images.max(initial=0) <= 1)
    return bool(np.isin(images, (0, 1)).all())


@njit(cache=True)
def _conv1_lut(image, lut, h1, w1):  # pragma: no cover - compiled
    rows, h, w = image.shape
    c1 = lut.shape[1]
    out = np.empty((rows, h1, w1, c1), dtype=np.float32)
    lit = np.empty((rows, h1, w1), dtype=np.bool_)  # a lit pixel in the window
    for r in range(rows):
        for i in range(h1):
            for j in range(w1):
                code = 0
                k = 0
                for dy in range(3):
                    y = 2 * i - 1 + dy
                    for dx in range(3):
                        x = 2 * j - 1 + dx
                        if 0 <= y < h and 0 <= x < w and image[r, y, x] != 0:
                            code |= 1 << k
                        k += 1
                out[r, i, j, :] = lut[code, :]
                lit[r, i, j] = code != 0
    return out, lit


@njit(cache=True)
def _conv2_side(y2, lit1, e_dark, e_lit):  # pragma: no cover - compiled
    """ReLU of conv2 and its worst case, zero where the side is certainly negative (channels last).

    ``lit1``: conv1's windows that hold a lit pixel; conv2's window of them covers its 7x7 image window.
    """
    rows, h2, w2, c2 = y2.shape
    _, h1, w1 = lit1.shape
    x2 = np.empty_like(y2)
    e2 = np.empty_like(y2)
    for r in range(rows):
        for i in range(h2):
            for j in range(w2):
                lit = False
                for y in range(max(0, 2 * i - 1), min(h1, 2 * i + 2)):
                    for x in range(max(0, 2 * j - 1), min(w1, 2 * j + 2)):
                        lit = lit or lit1[r, y, x]
                e = e_lit if lit else e_dark
                for c in range(c2):
                    v = y2[r, i, j, c]
                    x2[r, i, j, c] = max(v, np.float32(0))
                    e2[r, i, j, c] = np.float32(0) if v < -e[c] else e[c]
    return x2, e2


@njit(cache=True)
def _pool3(x2, e2, h3, w3):  # pragma: no cover - compiled
    """Per-channel maxima of x2 and e2 over conv3's windows (channels last; both are >= 0)."""
    rows, h2, w2, c2 = x2.shape
    px = np.zeros((rows, h3, w3, c2), dtype=np.float32)
    pe = np.zeros((rows, h3, w3, c2), dtype=np.float32)
    for r in range(rows):
        for i in range(h3):
            for j in range(w3):
                for y in range(max(0, 2 * i - 1), min(h2, 2 * i + 2)):
                    for x in range(max(0, 2 * j - 1), min(w2, 2 * j + 2)):
                        for c in range(c2):
                            px[r, i, j, c] = max(px[r, i, j, c], x2[r, y, x, c])
                            pe[r, i, j, c] = max(pe[r, i, j, c], e2[r, y, x, c])
    return px, pe


@njit(cache=True)
def _conv3_side(y3, e3):  # pragma: no cover - compiled
    """ReLU of conv3, its worst case after it, and its sides (rows of flattened channels-last units)."""
    rows, n = y3.shape
    x3 = np.empty((rows, n), dtype=np.float32)
    e3m = np.empty((rows, n), dtype=np.float32)
    pos = np.empty((rows, n), dtype=np.bool_)
    unc = np.empty((rows, n), dtype=np.bool_)
    for r in range(rows):
        for k in range(n):
            v = y3[r, k]
            e = e3[r, k]
            x3[r, k] = max(v, np.float32(0))
            pos[r, k] = v > e
            unc[r, k] = abs(v) <= e
            e3m[r, k] = np.float32(0) if v < -e else e
    return x3, e3m, pos, unc


@njit(cache=True)
def _conv3_back(grad, pos, unc, e3, r3):  # pragma: no cover - compiled
    """conv3's terms of the bound, and the gradient through its certain sides."""
    rows, n = grad.shape
    total = np.zeros(rows)
    kept = np.empty((rows, n), dtype=np.float32)
    for r in range(rows):
        s = 0.0
        for k in range(n):
            g = grad[r, k]
            if pos[r, k]:
                kept[r, k] = g
                s += abs(g) * r3[r, k]
            else:
                kept[r, k] = np.float32(0)
                if unc[r, k]:
                    s += abs(g) * e3[r, k]
        total[r] = s
    return kept, total


@njit(cache=True)
def _fold_dot(cols, e2):  # pragma: no cover - compiled
    """sum over conv2's units of |gradient| * e2, the gradient folded from conv3's columns (col2im; channels last)."""
    rows, h2, w2, c2 = e2.shape
    h3, w3 = cols.shape[1], cols.shape[2]
    total = np.zeros(rows)
    g = np.zeros((h2, w2, c2), dtype=np.float32)
    for r in range(rows):
        g[:] = 0
        for i in range(h3):
            for dy in range(3):
                y = 2 * i - 1 + dy
                if y < 0 or y >= h2:
                    continue
                for j in range(w3):
                    for dx in range(3):
                        x = 2 * j - 1 + dx
                        if 0 <= x < w2:
                            for c in range(c2):
                                g[y, x, c] += cols[r, i, j, dy, dx, c]
        s = 0.0
        for y in range(h2):
            for x in range(w2):
                for c in range(c2):
                    s += abs(g[y, x, c]) * e2[r, y, x, c]
        total[r] = s
    return total


__all__ = ["MARGIN", "GapCertificate", "gamma", "unsupported"]
