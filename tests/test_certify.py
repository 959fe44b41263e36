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
    previous = th.get_float32_matmul_precision()
    th.set_float32_matmul_precision("medium")  # torch may then multiply in bfloat16: no proof holds
    try:
        assert np.isinf(cert(obs["image"], obs["features"])[1]).all()
    finally:
        th.set_float32_matmul_precision(previous)
    conv = getattr(th.backends.mkldnn, "conv", None)
    if conv is not None and hasattr(conv, "fp32_precision"):  # oneDNN's own switch (torch >= 2.9)
        previous = conv.fp32_precision
        conv.fp32_precision = "bf16"
        try:
            assert np.isinf(cert(obs["image"], obs["features"])[1]).all()
        finally:
            conv.fp32_precision = previous
    assert np.isfinite(cert(obs["image"], obs["features"])[1]).all()
    winograd = GapCertificate(policy.net)  # a backend that is no plain sum of products: nothing is certified
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(th._C, "_select_conv_backend", lambda *args: th._C._ConvBackend.NnpackSpatial)
        assert np.isinf(winograd(obs["image"], obs["features"])[1]).all()
    # the recurrent network and any other architecture keep the float64 path
    drqn = load_model(REPO / "results/training/wildfire_drqn/cpu_seed0/best.zip")
    assert ModelPolicy(drqn, "drqn").certificate is None
    net = float64_q_network(model)
    net.features_extractor.net = "thesis"
    assert "network" in unsupported(net, 2)
    assert "actions" in unsupported(float64_q_network(model), 3)
    with pytest.raises(ValueError, match="cannot run"):
        GapCertificate(net)
