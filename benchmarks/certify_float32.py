"""How often float32 Q-values can *prove* the float64 greedy action, and at what cost (issue: fast validation).

Run ``python benchmarks/certify_float32.py`` (``--help`` for options; a few
minutes on 2 CPU cores). It flies ``--episodes`` validation episodes of a
committed compact model greedily on float64 Q-values (the reference,
:class:`experiments.lockstep.ModelPolicy`), keeps every observation, and then
asks of each drone row: does a float32 evaluation, with a rigorous bound on its
rounding error, decide the argmax that exact arithmetic (hence float64) gives?
It prints the share of rows each bound certifies, the rows it certified
wrongly (must be 0), and the cost per row beside plain float32 and float64;
the Markdown goes to the ``certify`` section of ``results/benchmarks.md``.

The bounds (``u = 2**-24``, ``gamma_n = n u / (1 - n u)``; a dot product of n
terms plus a bias, summed in float32 in any order, with or without FMA, is
off by at most ``gamma_{n+2} (|W| |x| + |b|)``; ReLU is 1-Lipschitz):

``per Q``
    The componentwise worst case carried through every layer,
    ``e_l = |W_l| e_{l-1} + gamma (|W_l| |x_{l-1}| + |b_l|)``, for each Q-value;
    certified when ``|Q0 - Q1| > e0 + e1``.
``gap``
    The same carried to the *gap* ``g = (w0 - w1) . h + (b0 - b1)``, computed in
    float64 from the last hidden layer: the common part of the two Q-values
    (their size is ~17 where the gap is ~0.02) no longer counts.
``certificate``
    :class:`experiments.certify.GapCertificate`, the bound validation uses
    (its docstring has the argument): conv1 and conv2 looked up in a table
    (float32 sums of 10 terms), conv3 in float32, the dense layers in
    float64, and the gap's error as the gap's gradient times each layer's
    error, through the ReLUs whose side the computed values prove, and a worst
    case for the others; a row counts as certified when the gap exceeds
    :data:`experiments.certify.MARGIN` times the bound.

Timings are per drone row, one thread, 200 rows a call (float64: 50, as
validation runs it); compare them within one run only.
"""

from __future__ import annotations

import argparse
import pathlib
import sys
import time
from typing import Any

import numpy as np
import torch as th
import torch.nn.functional as F

ROOT = pathlib.Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # run as a script from anywhere
    sys.path.insert(0, str(ROOT))

from benchmarks._report import OtherProcesses, git_commit, machine, publish  # noqa: E402
from benchmarks.bench_validation import DEFAULT_MODELS  # noqa: E402
from experiments.certify import MARGIN, GapCertificate, gamma  # noqa: E402


class CompactNet:
    """The float32 weights of a compact :class:`algorithms.policies.SwarmQNetwork`, in the order they are applied."""

    def __init__(self, net64: Any) -> None:
        fe = net64.features_extractor
        if fe.net != "compact":
            raise ValueError(f"this benchmark handles the compact network, not {fe.net!r}")
        p = [m for m in fe.image_net if isinstance(m, th.nn.Conv2d)]
        if [m.stride for m in p] != [(2, 2)] * 3 or [m.padding for m in p] != [(1, 1)] * 3:
            raise ValueError("expected three 3x3 convolutions of stride 2, padding 1")

        def f32(t: th.Tensor) -> th.Tensor:
            return t.detach().float().contiguous()

        self.convs = [(f32(m.weight), f32(m.bias)) for m in p]
        self.image_fc = [(f32(m.weight), f32(m.bias)) for m in fe.image_net if isinstance(m, th.nn.Linear)]
        self.feature_fc = [(f32(m.weight), f32(m.bias)) for m in fe.feature_net if isinstance(m, th.nn.Linear)]
        *hidden, out = [m for m in net64.q_net if isinstance(m, th.nn.Linear)]
        self.head = [(f32(m.weight), f32(m.bias)) for m in hidden]
        self.out = (f32(out.weight), f32(out.bias))
        self.wd = (out.weight[0] - out.weight[1]).detach().double()  # exact: a difference of two float32
        self.bd = float(out.bias[0] - out.bias[1])

    def q32(self, image: th.Tensor, features: th.Tensor) -> th.Tensor:
        x = image
        for w, b in self.convs:
            x = F.conv2d(x, w, b, 2, 1).relu_()
        x = x.flatten(1)
        for w, b in self.image_fc:
            x = F.linear(x, w, b).relu_()
        f = features
        for w, b in self.feature_fc:
            f = F.linear(f, w, b).relu_()
        x = th.cat((x, f), 1)
        for w, b in self.head:
            x = F.linear(x, w, b).relu_()
        return F.linear(x, *self.out)


def worst_case(net: CompactNet, image: th.Tensor, features: th.Tensor) -> tuple[np.ndarray, ...]:
    """``per Q`` and ``gap``: float32 Q-values, their gap and the two worst-case bounds (module docstring)."""

    def layer(x: th.Tensor, e: th.Tensor | None, w: th.Tensor, b: th.Tensor, conv: bool):
        n = w[0].numel() + 2
        v = gamma(n) * x.abs() + (e if e is not None else 0.0)
        if conv:
            y, e = F.conv2d(x, w, b, 2, 1), F.conv2d(v, w.abs(), None, 2, 1) + gamma(n) * b.abs()[:, None, None]
        else:
            y, e = F.linear(x, w, b), F.linear(v, w.abs()) + gamma(n) * b.abs()
        return y.relu(), th.where(y + e <= 0, 0.0, e)  # both sides negative: no error after the ReLU

    x, e = image, None
    for w, b in net.convs:
        x, e = layer(x, e, w, b, True)
    x, e = x.flatten(1), e.flatten(1)
    for w, b in net.image_fc:
        x, e = layer(x, e, w, b, False)
    f, ef = features, None
    for w, b in net.feature_fc:
        f, ef = layer(f, ef, w, b, False)
    x, e = th.cat((x, f), 1), th.cat((e, ef), 1)
    for w, b in net.head:
        x, e = layer(x, e, w, b, False)
    w, b = net.out
    n = w.shape[1] + 2
    q = F.linear(x, w, b)
    eq = F.linear(e + gamma(n) * x, w.abs()) + gamma(n) * b.abs()
    gap = x.double() @ net.wd + net.bd
    egap = e.double() @ net.wd.abs() + 1e-12 * (x.double() @ net.wd.abs() + abs(net.bd))
    return q.double().numpy(), eq.double().numpy(), gap.numpy(), egap.numpy()


def collect(model_path: pathlib.Path, episodes: int) -> tuple[Any, dict[str, np.ndarray], np.ndarray, str]:
    """Fly ``episodes`` validation episodes on float64 Q-values; every observation and its float64 Q-values."""
    from experiments.lockstep import ModelPolicy, load_model
    from experiments.validate import VALIDATION_SEEDS
    from surveillance_env import SurveillanceEnv
    from surveillance_env.rollout import rollout

    model = load_model(model_path)
    task = model.metadata["task"]
    policy = ModelPolicy(model)
    images, features, qs = [], [], []

    class Keep:
        name = "keep"

        def start(self, seeds, n):
            policy.start(seeds, n)

        def act(self, observation):
            q = policy.q_values(observation)
            images.append(np.asarray(observation["image"]).copy())
            features.append(np.asarray(observation["features"]).copy())
            qs.append(q)
            return np.argmax(q, axis=1)

    n = int(model.shape.n_drones)
    env_params = dict(model.metadata.get("env_params") or {})
    envs = [SurveillanceEnv(task, n_drones=n, **env_params) for _ in range(episodes)]
    rollout(envs, Keep(), seeds=list(VALIDATION_SEEDS[:episodes]))
    obs = {"image": np.concatenate(images), "features": np.concatenate(features)}
    return policy, obs, np.concatenate(qs), task


def per_row_seconds(fn, batches: list) -> float:
    fn(*batches[0])
    t0 = time.perf_counter()
    for batch in batches:
        fn(*batch)
    return (time.perf_counter() - t0) / sum(len(b[0]) for b in batches)


def measure(model_path: pathlib.Path, episodes: int, rows: int) -> list[str]:
    from experiments.lockstep import _feedforward

    policy, obs, q64, task = collect(model_path, episodes)
    rng = np.random.default_rng(0)
    keep = np.sort(rng.choice(len(q64), size=min(rows, len(q64)), replace=False))
    image = th.from_numpy(obs["image"][keep].astype(np.float32))
    features = th.from_numpy(obs["features"][keep].astype(np.float32))
    reference = np.argmax(q64[keep], axis=1)  # float64, as validation: ties give action 0
    net = CompactNet(policy.net)
    certificate = GapCertificate(policy.net)
    b200 = [(image[i : i + 200], features[i : i + 200]) for i in range(0, len(keep), 200)]
    b50 = [(image[i : i + 50].double(), features[i : i + 50].double()) for i in range(0, len(keep), 50)]
    th.set_num_threads(1)
    with th.inference_mode(), OtherProcesses() as other:
        parts = [worst_case(net, *b) for b in b200]
        q, eq, gap, egap = (np.concatenate([p[k] for p in parts]) for k in range(4))
        parts = [certificate(i.numpy().astype(np.uint8), f.numpy()) for i, f in b200]
        ggap, gbound = (np.concatenate([p[k] for p in parts]) for k in range(2))
        t32 = per_row_seconds(net.q32, b200)
        t_worst = per_row_seconds(lambda i, f: worst_case(net, i, f), b200)
        b200_obs = [(i.numpy().astype(np.uint8), f.numpy()) for i, f in b200]
        t_grad = per_row_seconds(certificate, b200_obs)
        t64 = per_row_seconds(lambda i, f: _feedforward(policy.net, {"image": i, "features": f}), b50)
    plain = np.argmax(q, axis=1)
    rel = np.abs(q64[keep, 0] - q64[keep, 1]) / np.abs(q64[keep]).max(axis=1)
    lines = [
        f"### {model_path.parent.parent.name} {model_path.parent.name} {model_path.stem} ({task})",
        "",
        f"{len(keep):,} drone rows drawn from {episodes} validation episodes ({len(q64):,} rows). Plain float32 "
        f"picks another action than float64 on {int((plain != reference).sum())} of them; the two Q-values agree "
        f"to 1e-4 of their size on {np.mean(rel < 1e-4):.1%} and to 1e-3 on {np.mean(rel < 1e-3):.1%}.",
        "",
        "| bound | rows certified | certified wrongly | us per row | median bound / gap |",
        "|---|---:|---:|---:|---:|",
    ]
    for name, ok, action, bound, size, cost in (
        ("per Q", np.abs(q[:, 0] - q[:, 1]) > eq.sum(1), plain, eq.sum(1), np.abs(q[:, 0] - q[:, 1]), t_worst),
        ("gap", np.abs(gap) > egap, np.where(gap > 0, 0, 1), egap, np.abs(gap), t_worst),
        ("certificate", np.abs(ggap) > MARGIN * gbound, np.where(ggap > 0, 0, 1), gbound, np.abs(ggap), t_grad),
    ):
        lines.append(
            f"| {name} | {ok.mean():.2%} | {int((ok & (action != reference)).sum())} | {cost * 1e6:.1f} "
            f"| {np.median(bound / np.maximum(size, 1e-300)):.2g} |"
        )
    lines += [
        "",
        f"Plain float32 (200 rows a call): {t32 * 1e6:.1f} us per row; float64 as validation runs it (50 rows a "
        f"call): {t64 * 1e6:.1f} us per row ({t64 / t32:.1f}x float32). While it ran, {other.text()}.",
        "",
    ]
    return lines


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("models", nargs="*", type=pathlib.Path, default=[ROOT / m for m in DEFAULT_MODELS])
    parser.add_argument("--episodes", type=int, default=4, help="validation episodes flown per model")
    parser.add_argument("--rows", type=int, default=10_000, help="drone rows drawn from them")
    parser.add_argument("--print", action="store_true", help="print the section without writing it")
    args = parser.parse_args(argv)
    if args.episodes < 1 or args.rows < 200:
        parser.error("--episodes must be >= 1 and --rows >= 200")
    lines = [
        "## Certified float32 greedy actions (`benchmarks/certify_float32.py`)",
        "",
        f"Commit {git_commit()}, {machine()}, one thread. The bounds are in the script's docstring.",
        "",
    ]
    for path in args.models:
        lines += measure(path, args.episodes, args.rows)
    publish("certify", lines, not args.print)
    return 0


if __name__ == "__main__":
    sys.exit(main())
