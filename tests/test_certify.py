"""Certified float32 greedy actions (experiments.certify): always the float64 path's actions."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from experiments.certify import MARGIN
from experiments.lockstep import ModelPolicy, load_model

REPO = Path(__file__).resolve().parents[1]
MODELS = {
    "wildfire": REPO / "results/training/wildfire_dqn_independent/cpu_seed0/best.zip",
    "flood": REPO / "results/training/flood_dqn/cpu_seed0/best.zip",
}


class _Both:
    """Flies the float64 path's actions and checks, at every step, that the certified path picks the same."""

    name = "both"

    def __init__(self, model, keep_every: int = 97) -> None:
        self.keep_every = keep_every
        self.reference = ModelPolicy(model, "float64", certified=False)
        self.certified = ModelPolicy(model, "certified")
        self.steps = self.rows = 0
        self.observations: list[dict[str, np.ndarray]] = []

    def start(self, seeds, n_drones) -> None:
        self.reference.start(seeds, n_drones)
        self.certified.start(seeds, n_drones)

    def act(self, observation):
        expected = self.reference.act(observation)
        np.testing.assert_array_equal(self.certified.act(observation), expected, err_msg=f"step {self.steps}")
        if self.steps % self.keep_every == 0:
            self.observations.append({k: np.array(v) for k, v in observation.items()})
        self.steps += 1
        self.rows += len(expected)
        return expected


@pytest.mark.parametrize("task", ["wildfire", "flood"])
def test_certified_actions_are_the_float64_actions_at_every_step_of_validation_episodes(task):
    from experiments.validate import VALIDATION_SEEDS, validate_policy

    model = load_model(MODELS[task])
    both = _Both(model)
    assert both.certified.certificate is not None and both.reference.certificate is None
    params = dict(model.metadata.get("env_params") or {}, episode_steps=800)
    validate_policy(both, task, list(VALIDATION_SEEDS[:3]), 2, params, progress=False)
    cert = both.certified.certificate
    assert cert.rows_seen == both.rows == 3 * 2 * 800
    # most rows are proven from float32; some are not, so the float64 fallback ran too
    assert 0.8 * both.rows < cert.rows_certified < both.rows
    assert both.certified.describe()["actions"].startswith("float32")


def test_constructed_near_ties_are_left_to_float64_and_every_action_stays_float64s():
    import torch as th

    from experiments.validate import VALIDATION_SEEDS, validate_policy

    model = load_model(MODELS["wildfire"])
    both = _Both(model, keep_every=7)
    validate_policy(both, "wildfire", list(VALIDATION_SEEDS[:2]), 2, {"episode_steps": 600}, progress=False)
    obs = {k: np.concatenate([o[k] for o in both.observations]) for k in ("image", "features")}
    q = ModelPolicy(model, "float64", certified=False)._feedforward_q(obs["image"], obs["features"])
    gaps = q[:, 0] - q[:, 1]
    out = model.q_net.q_net[-1]
    original = out.bias.detach().clone()
    rng = np.random.default_rng(0)
    ties = 0
    try:
        for k in rng.choice(len(gaps), size=6, replace=False):
            for offset in (0.0, 1e-8, -1e-8, 1e-3):  # row k's gap becomes about that (float32 rounds the bias)
                with th.no_grad():
                    out.bias.copy_(original)
                    out.bias[1] += float(gaps[k] - offset * np.abs(q[k]).max())
                reference = ModelPolicy(model, "float64", certified=False)
                certified = ModelPolicy(model, "certified")
                shifted = reference._feedforward_q(obs["image"], obs["features"])
                expected = np.argmax(shifted, axis=1)
                np.testing.assert_array_equal(certified.act(obs), expected, err_msg=f"row {k}, offset {offset}")
                gap_k = shifted[k, 0] - shifted[k, 1]
                g32, bound = certified.certificate(obs["image"][k : k + 1], obs["features"][k : k + 1])
                if abs(gap_k) < 0.1 * bound[0]:  # a near-tie, far inside the bound: row k must go to float64
                    ties += 1
                    assert certified.certificate.rows_certified < len(gaps)
                    assert not abs(g32[0]) > MARGIN * bound[0], f"row {k}: a gap of {gap_k:.2e} was certified"
    finally:
        with th.no_grad():
            out.bias.copy_(original)
    assert ties >= 6  # the near-ties were made


def _bound_from_its_formulas(cert, images, features):
    """The gap and its bound as the module docstring writes them, in float64 numpy, from the lookups' and
    conv3's outputs: another implementation of what the certificate's compiled tail computes."""
    from experiments.certify import _SLACK, _channels_last_columns, _conv3_32

    rows, (c3, c2) = len(images), cert.w3.shape[:2]
    x2, pooled = cert.conv12(np.ascontiguousarray(images[:, 0]))
    y3 = _conv3_32(x2, cert.w3t, cert.b3p, c2)[..., :c3].astype(np.float64)
    h3, w3 = y3.shape[1:3]
    s3 = np.abs(cert.w3.numpy().astype(np.float64)).sum((2, 3)).T  # (c2, c3)
    sums = [p[..., :c2].astype(np.float64) @ s3 for p in pooled]
    worst3 = sums[1] * (1 + _SLACK) + cert.g3 * (sums[0] + np.abs(cert.b3.numpy()))
    x, e = np.maximum(y3, 0).reshape(rows, -1), np.where(y3 < -worst3, 0, worst3).reshape(rows, -1)
    e3, tape = e, []

    def dense(layer, x, e, w=None):
        w = (layer.w.numpy() if w is None else w).astype(np.float64)
        y = x @ w.T + layer.b64.numpy()
        rho = x.max(1, initial=0)[:, None] * layer.rho_w + layer.rho_b
        pre = rho + (e @ np.abs(w).T) * layer.inflate
        certain = y > pre
        tape.append((w, certain, np.where(certain, rho, np.where(y >= -pre, pre, 0))))
        return np.where(certain, y, np.where(y >= -pre, np.maximum(y, 0), 0)), np.where(y >= -pre, pre, 0)

    first = _channels_last_columns((cert.image_fc or cert.head)[0].w.numpy(), c3, h3, w3)  # conv3's channels last
    for k, layer in enumerate(cert.image_fc):
        x, e = dense(layer, x, e, first if k == 0 else None)
    f, ef = features.astype(np.float64), np.zeros(features.shape)
    for layer in cert.feature_fc:
        f, ef = dense(layer, f, ef)
    x, e = np.concatenate((x, f), 1), np.concatenate((e, ef), 1)
    for k, layer in enumerate(cert.head):
        x, e = dense(layer, x, e, first if k == 0 and not cert.image_fc else None)
    gap = x @ cert.wd + cert.bd

    def back(entries, grad):  # the gradient through the certain sides; |grad| . cost of each layer
        total = np.zeros(rows)
        for w, certain, cost in reversed(entries):
            total, grad = total + (np.abs(grad) * cost).sum(1), (grad * certain) @ w
        return total, grad

    n_img, n_feat = len(cert.image_fc), len(cert.feature_fc)
    total, grad = back(tape[n_img + n_feat :], np.broadcast_to(cert.wd, (rows, len(cert.wd))))
    split = cert.image_fc[-1].m if n_img else e3.shape[1]  # the head's inputs: the image branch's, the features'
    total += back(tape[n_img : n_img + n_feat], grad[:, split:])[0]
    in_image, grad3 = back(tape[:n_img], grad[:, :split])
    total += in_image + (np.abs(grad3) * e3).sum(1)  # conv3's output, off by at most its worst case
    worst = e @ np.abs(cert.wd)
    size = x @ cert.wsize + cert.bsize
    return gap, total * (1 + 1e-3) + cert.second_order * worst + 1e-12 * size + 1e-20


def test_the_bound_holds_on_every_row_and_each_rows_bound_is_its_own():
    """The compact network (an image branch, a feature branch, the head) on images from dark to half lit."""
    model = load_model(MODELS["flood"])
    cert = ModelPolicy(model, "certified").certificate
    reference = ModelPolicy(model, "float64", certified=False)
    rng = np.random.default_rng(7)
    rows = 2 * cert.BLOCK_ROWS + 37  # rows in three blocks
    density = rng.choice([0.0, 0.02, 0.1, 0.3, 0.5], size=(rows, 1, 1, 1))
    images = (rng.random((rows, 1, 30, 40)) < density).astype(np.uint8)
    features = (rng.normal(size=(rows, 5)) * rng.choice([0.1, 1.0, 30.0], size=(rows, 1))).astype(np.float32)
    gap, bound = cert(images, features)
    q = reference._feedforward_q(images, features)
    exact = q[:, 0] - q[:, 1]
    assert (np.abs(gap - exact) <= bound).all()
    # each term of the bound is there: the formulas evaluated apart in float64 give it (float32 sums aside)
    gap64, bound64 = _bound_from_its_formulas(cert, images, features)
    np.testing.assert_allclose(gap, gap64, rtol=1e-9, atol=0)
    np.testing.assert_allclose(bound, bound64, rtol=1e-4, atol=0)
    assert (bound > 0).all() and (bound < 1e-3 * (np.abs(q).sum(1) + 1)).all()  # a bound, and a tight one
    assert (np.abs(gap) > MARGIN * bound).mean() > 0.9
    for k in (0, cert.BLOCK_ROWS - 1, cert.BLOCK_ROWS, rows - 1):  # alone, or in other company: the same bits
        g1, b1 = cert(images[k : k + 1], features[k : k + 1])
        assert (g1[0], b1[0]) == (gap[k], bound[k])
    g2, b2 = cert(images[::-1], features[::-1])
    np.testing.assert_array_equal(g2[::-1], gap)
    np.testing.assert_array_equal(b2[::-1], bound)


def test_the_certificate_declines_what_it_cannot_prove():
    import torch as th

    from experiments.certify import GapCertificate, unsupported
    from experiments.lockstep import float64_q_network

    model = load_model(MODELS["wildfire"])
    policy = ModelPolicy(model, "certified")
    cert = policy.certificate
    rng = np.random.default_rng(1)
    obs = {
        "image": (rng.random((8, 1, 30, 40)) < 0.3).astype(np.uint8),
        "features": rng.normal(size=(8, model.observation_space["features"].shape[0])).astype(np.float32),
    }
    gap, bound = cert(obs["image"], obs["features"])
    assert np.isfinite(bound).all() and (bound > 0).all()
    greyscale = dict(obs, image=obs["image"] * np.uint8(2))  # not a 0/1 image: nothing is certified
    assert np.isinf(cert(greyscale["image"], greyscale["features"])[1]).all()
    reference = ModelPolicy(model, "float64", certified=False)
    np.testing.assert_array_equal(policy.act(greyscale), reference.act(greyscale))
    # the certificate's arithmetic is its own compiled loops: torch's lower-precision switches change no bound
    previous = th.get_float32_matmul_precision()
    th.set_float32_matmul_precision("medium")  # torch may then multiply in bfloat16
    try:
        np.testing.assert_array_equal(cert(obs["image"], obs["features"])[1], bound)
    finally:
        th.set_float32_matmul_precision(previous)
    conv = getattr(th.backends.mkldnn, "conv", None)
    if conv is not None and hasattr(conv, "fp32_precision"):  # oneDNN's own switch (torch >= 2.9)
        previous = conv.fp32_precision
        conv.fp32_precision = "bf16"
        try:
            np.testing.assert_array_equal(cert(obs["image"], obs["features"])[1], bound)
        finally:
            conv.fp32_precision = previous
    assert np.isfinite(cert(obs["image"], obs["features"])[1]).all()
    # the recurrent network and any other architecture keep the float64 path
    drqn = load_model(REPO / "results/training/wildfire_drqn/cpu_seed0/best.zip")
    assert ModelPolicy(drqn, "drqn").certificate is None
    net = float64_q_network(model)
    net.features_extractor.net = "thesis"
    assert "network" in unsupported(net, 2)
    assert "actions" in unsupported(float64_q_network(model), 3)
    with pytest.raises(ValueError, match="cannot run"):
        GapCertificate(net)


def test_the_recurrent_network_runs_float64_with_lookups_and_acts_as_the_reference_at_every_step():
    from experiments.validate import VALIDATION_SEEDS, validate_policy

    model = load_model(REPO / "results/training/wildfire_drqn/cpu_seed0/best.zip")
    both = _Both(model)
    assert both.certified.certificate is None  # nothing certifies the LSTM: float64 throughout
    assert both.certified.lookup is not None and both.reference.lookup is None
    validate_policy(both, "wildfire", list(VALIDATION_SEEDS[:3]), 2, {"episode_steps": 800}, progress=False)
    assert both.rows == 3 * 2 * 800
    assert "lookup" in both.certified.describe()["actions"]


def test_the_recurrent_step_in_compiled_loops_is_torchs_float64_lstm_and_each_rows_its_own():
    model = load_model(REPO / "results/training/wildfire_drqn/cpu_seed0/best.zip")
    ours, reference = ModelPolicy(model, "drqn"), ModelPolicy(model, "float64", certified=False)
    assert ours.recurrent64 is not None and reference.recurrent64 is None
    assert ours.recurrent64.lookup is ours.lookup  # its tables made once
    rng = np.random.default_rng(3)
    swarms, n = 4, ours.n_drones
    n_features = model.observation_space["features"].shape[0]
    steps = [
        {
            "image": (rng.random((swarms * n, 1, 30, 40)) < rng.choice([0.0, 0.05, 0.3])).astype(np.uint8),
            "features": rng.normal(size=(swarms * n, n_features)).astype(np.float32),
        }
        for _ in range(12)
    ]
    one = ModelPolicy(model, "one swarm")  # the last swarm flown alone: the same bits
    for policy, k in ((ours, swarms), (reference, swarms), (one, 1)):
        policy.start(list(range(k)), n)
    for obs in steps:
        q, q_ref = ours.q_values(obs), reference.q_values(obs)
        np.testing.assert_allclose(q, q_ref, rtol=1e-12, atol=1e-12 * np.abs(q_ref).max())
        for mine, theirs in zip(ours._state, reference._state):
            np.testing.assert_allclose(mine, theirs, rtol=0, atol=1e-12)
        alone = one.q_values({k: v[-n:] for k, v in obs.items()})
        np.testing.assert_array_equal(alone, q[-n:])
    assert np.abs(ours._state[0]).max() > 0.01  # the state moved


@pytest.mark.parametrize("shape", [(30, 40), (31, 41), (7, 10), (1, 1)])
def test_conv1_and_conv2_by_lookup_are_the_convolutions_with_their_bounds(shape):
    import torch as th
    import torch.nn.functional as F

    from experiments.certify import Conv12Lookup, _conv12_64, _dark_sums, _out, conv12_table

    rng = np.random.default_rng(3)
    c1, c2 = 16, 32
    w1, b1 = rng.normal(size=(c1, 1, 3, 3)).astype(np.float32), rng.normal(size=c1).astype(np.float32)
    w2, b2 = (rng.normal(size=(c2, c1, 3, 3)) / 12).astype(np.float32), rng.normal(size=c2).astype(np.float32)
    images = (rng.random((12, *shape)) < 0.15).astype(np.uint8)
    images[0] = 0  # all dark: every unit and window takes the values made once
    images[1] = 1
    images[2] = 0
    images[2, shape[0] // 2, shape[1] // 2] = 1  # one lit pixel: dark units and windows beside lit ones
    t = {k: th.from_numpy(v).double() for k, v in dict(w1=w1, b1=b1, w2=w2, b2=b2).items()}
    x1 = F.conv2d(th.from_numpy(images[:, None]).double(), t["w1"], t["b1"], 2, 1).relu()
    y2 = F.conv2d(x1, t["w2"], t["b2"], 2, 1)
    exact = y2.relu().permute(0, 2, 3, 1).numpy()  # float64, as the reference path

    table64 = conv12_table(w1, b1, w2, b2)
    looked_up = _conv12_64(images, table64, _dark_sums(table64, *shape))
    np.testing.assert_allclose(looked_up, exact, rtol=0, atol=1e-12 * np.abs(exact).max())

    h3, w3 = _out(_out(_out(shape[0]))), _out(_out(_out(shape[1])))
    x2, pooled = Conv12Lookup(w1, b1, w2, b2)(images)
    assert x2.dtype == np.float32 and pooled.shape == (2, 12, h3, w3, c2)
    # the float32 sums lie within their bound e2, and the bound is far from loose
    error = np.abs(x2.astype(np.float64) - exact)
    e2_max = F.max_pool2d(th.from_numpy(error).permute(0, 3, 1, 2), 3, 2, 1).permute(0, 2, 3, 1).numpy()
    assert (e2_max <= pooled[1]).all()
    assert 0 < error.max() and pooled[1].max() < 1e-4 * np.abs(exact).max()
    # the pooled maxima are conv3's windows' maxima of x2
    px = F.max_pool2d(th.from_numpy(x2).permute(0, 3, 1, 2), 3, 2, 1).permute(0, 2, 3, 1).numpy()
    np.testing.assert_array_equal(pooled[0], px)


def test_a_network_without_dense_branches_is_certified_as_its_float64_forward_says():
    """BenchMARL's CNN layout: conv3's output flattened, the raw features after it, then the head."""
    import torch as th
    import torch.nn.functional as F

    from experiments.certify import Float64Lookup, GapCertificate, Layers, unsupported_layers
    from experiments.lockstep import float64_q_network

    rng = np.random.default_rng(5)

    def dense(n_out, n_in):
        w = rng.normal(size=(n_out, n_in)) / np.sqrt(n_in)
        return th.tensor(w, dtype=th.float32), th.tensor(rng.normal(size=n_out) / 10, dtype=th.float32)

    def conv(c_out, c_in):
        w = rng.normal(size=(c_out, c_in, 3, 3)) / np.sqrt(9 * c_in)
        return th.tensor(w, dtype=th.float32), th.tensor(rng.normal(size=c_out) / 10, dtype=th.float32)

    convs = (conv(16, 1), conv(32, 16), conv(32, 32))
    head, out = (dense(64, 32 * 4 * 5 + 5), dense(64, 64)), dense(2, 64)
    layers = Layers(convs, (), (), head, out)
    assert unsupported_layers(layers) is None
    assert "actions" in unsupported_layers(Layers(convs, (), (), head, dense(3, 64)))
    images = (rng.random((400, 1, 30, 40)) < 0.05).astype(np.uint8)
    features = rng.normal(size=(400, 5)).astype(np.float32)

    def float64_gap(out_bias):
        x = th.from_numpy(images).double()
        for w, b in convs:
            x = F.conv2d(x, w.double(), b.double(), 2, 1).relu()
        x = th.cat((x.flatten(1), th.from_numpy(features).double()), 1)
        for w, b in head:
            x = F.linear(x, w.double(), b.double()).relu()
        q = F.linear(x, out[0].double(), out_bias.double()).numpy()
        return q[:, 0] - q[:, 1]

    exact = float64_gap(out[1])
    cert = GapCertificate(layers)
    gap, bound = cert(images, features)
    assert (np.abs(gap - exact) <= bound).all()  # the bound holds on every row
    gap64, bound64 = _bound_from_its_formulas(cert, images, features)  # and it is the docstring's
    np.testing.assert_allclose(gap, gap64, rtol=1e-9, atol=0)
    np.testing.assert_allclose(bound, bound64, rtol=1e-4, atol=0)
    # the rows left to float64: the whole network by lookup, torch's float64 in another order, each row its own
    lookup = Float64Lookup(layers)
    q = lookup.outputs(images, features)
    np.testing.assert_allclose(q[:, 0] - q[:, 1], exact, rtol=0, atol=1e-12 * np.abs(q).max())
    np.testing.assert_array_equal(lookup.outputs(images[7:9], features[7:9]), q[7:9])
    with pytest.raises(ValueError, match="features extractor only"):
        Float64Lookup(float64_q_network(load_model(MODELS["wildfire"]))).outputs(images, features)
    certified = np.abs(gap) > MARGIN * bound
    assert certified.mean() > 0.9
    np.testing.assert_array_equal(gap[certified] > 0, exact[certified] > 0)
    # near-ties: shift the second output's bias so that rows' gaps become about 1e-9 of their size
    ties = 0
    for k in rng.choice(len(exact), size=5, replace=False):
        bias = out[1].clone()
        bias[1] += float(exact[k]) - 1e-9 * abs(float(exact[k]))
        tied = float64_gap(bias)
        gap, bound = GapCertificate(Layers(convs, (), (), head, (out[0], bias)))(images, features)
        if abs(tied[k]) < 0.1 * bound[k]:
            ties += 1
            assert not abs(gap[k]) > MARGIN * bound[k], f"row {k}: a gap of {tied[k]:.2e} was certified"
        certified = np.abs(gap) > MARGIN * bound
        np.testing.assert_array_equal(gap[certified] > 0, tied[certified] > 0)
    assert ties == 5


def test_the_float64_lookup_is_the_networks_float64_features_and_each_row_its_own():
    import torch as th

    from experiments.certify import Float64Lookup
    from experiments.lockstep import float64_q_network

    net = float64_q_network(load_model(REPO / "results/training/wildfire_drqn/cpu_seed0/best.zip"))
    fe = net.features_extractor
    rng = np.random.default_rng(5)
    images = (rng.random((24, 1, 30, 40)) < np.linspace(0.0, 0.6, 24)[:, None, None, None]).astype(np.uint8)
    features = rng.standard_normal((24, fe.feature_net[0].in_features)).astype(np.float32)
    lookup = Float64Lookup(net)
    with th.inference_mode():
        got = lookup(images, features).numpy()
        image_net = fe.image_net(th.from_numpy(images.astype(np.float64)))
        expected = th.cat((image_net, fe.feature_net(th.from_numpy(features.astype(np.float64)))), 1).numpy()
    # float64 in another order: within float64's rounding of 640-term sums (gamma64(640) < 1e-13)
    np.testing.assert_allclose(got, expected, rtol=1e-12, atol=1e-12 * np.abs(expected).max())
    assert np.count_nonzero(got != expected) > 0  # another order: not torch's bits (the check is not vacuous)


@pytest.mark.parametrize("rows", [1, 6, 9])
def test_conv3_in_float32_is_a_sum_of_products_within_its_bound_and_each_row_its_own(rows):
    import torch as th
    import torch.nn.functional as F

    from experiments.certify import _conv3_32, gamma

    rng = np.random.default_rng(rows)
    x2 = np.maximum(rng.standard_normal((rows, 8, 10, 32)), 0).astype(np.float32)  # 16 channels, padded to 32
    x2[..., 16:] = 0
    w3, b3 = rng.standard_normal((24, 16, 3, 3)).astype(np.float32), rng.standard_normal(24).astype(np.float32)
    w3t = np.zeros((3, 3, 32, 32), dtype=np.float32)
    w3t[:, :, :16, :24] = w3.transpose(2, 3, 1, 0)
    b3p = np.zeros(32, dtype=np.float32)
    b3p[:24] = b3
    got = _conv3_32(x2, w3t, b3p, 16)[..., :24]
    x = th.from_numpy(x2[..., :16].astype(np.float64)).permute(0, 3, 1, 2)
    exact = F.conv2d(x, th.from_numpy(w3).double(), th.from_numpy(b3).double(), 2, 1).permute(0, 2, 3, 1).numpy()
    size = F.conv2d(x, th.from_numpy(np.abs(w3)).double(), th.from_numpy(np.abs(b3)).double(), 2, 1)
    bound = gamma(16 * 9 + 1) * size.permute(0, 2, 3, 1).numpy()
    assert (np.abs(got - exact) <= bound).all() and np.abs(got - exact).max() > 0
    alone = np.concatenate([_conv3_32(x2[k : k + 1], w3t, b3p, 16) for k in range(rows)])[..., :24]
    np.testing.assert_array_equal(alone, got)  # whichever images go with it
    with pytest.raises(ValueError, match="multiple of 32"):
        _conv3_32(x2, np.ascontiguousarray(w3t[..., :24]), b3p[:24], 16)


@pytest.mark.parametrize("shape", [(8, 10), (4, 5), (1, 1), (3, 2)])
def test_conv3_in_float64_is_torchs_convolution_in_another_order(shape):
    import torch as th
    import torch.nn.functional as F

    from experiments.certify import _conv3_64

    rng = np.random.default_rng(len(shape) + shape[0])
    x2 = np.maximum(rng.standard_normal((6, *shape, 24)), 0.0)  # about half zeros, as after a ReLU
    w3, b3 = rng.standard_normal((64, 24, 3, 3)), rng.standard_normal(64)
    w3t = np.ascontiguousarray(w3.transpose(2, 3, 1, 0))
    got = _conv3_64(x2, w3t, b3).transpose(0, 3, 1, 2)  # channels last
    expected = F.conv2d(th.from_numpy(x2).permute(0, 3, 1, 2), th.from_numpy(w3), th.from_numpy(b3), 2, 1).numpy()
    assert got.shape == expected.shape
    size = F.conv2d(th.from_numpy(x2).permute(0, 3, 1, 2), th.from_numpy(np.abs(w3)), th.from_numpy(np.abs(b3)), 2, 1)
    assert (np.abs(got - expected) <= 1e-13 * size.numpy()).all()
    alone = np.concatenate([_conv3_64(x2[k : k + 1], w3t, b3) for k in range(6)])
    np.testing.assert_array_equal(alone.transpose(0, 3, 1, 2), got)  # a row's bits do not depend on the rows beside it
    with pytest.raises(ValueError, match="multiple of 32"):  # the kernel's vectors would run past the arrays
        _conv3_64(x2, np.ascontiguousarray(w3t[..., :16]), b3[:16])
