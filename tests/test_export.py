"""ONNX export: onnxruntime agrees with PyTorch; the onboard runner's API."""

from __future__ import annotations

import pathlib
import subprocess
import sys
import textwrap

import numpy as np
import pytest
import torch as th
from torch import nn

from algorithms.export import OnboardPolicy, RecurrentState, _onnxscript_available, export_module, export_onnx
from algorithms.madqn import MultiAgentDQN
from algorithms.testing.envs import CorridorSwarmVecEnv

EXPORTERS = [
    "torchscript",
    pytest.param("dynamo", marks=pytest.mark.skipif(not _onnxscript_available(), reason="needs onnxscript")),
]

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def make_model(net: str, precision: str = "fp32", n_drones: int = 2) -> MultiAgentDQN:
    env = CorridorSwarmVecEnv(n_envs=1, n_drones=n_drones, seed=0)  # the real (1, 30, 40) image
    return MultiAgentDQN(env, net=net, precision=precision, seed=0, buffer_size=100)


def real_obs(batch: int, n_drones: int = 2, seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    # Sparse images like a fire seen from above, features of the real scale.
    return {
        "image": (rng.random((batch, 1, 30, 40)) < 0.2).astype(np.uint8),
        "features": rng.uniform(-1, 1, (batch, 1 + 4 * (n_drones - 1))).astype(np.float32),
    }


@pytest.mark.parametrize("exporter", EXPORTERS)
@pytest.mark.parametrize("net", ["thesis", "compact"])
def test_onnx_agrees_with_torch(tmp_path, net, exporter):
    model = make_model(net)
    path = export_onnx(model, tmp_path / f"{net}.onnx", exporter=exporter)
    policy = OnboardPolicy(path)
    obs = real_obs(64)
    np.testing.assert_allclose(policy.q_values(obs["image"], obs["features"]), model.q_values(obs), atol=1e-5, rtol=0)
    assert np.array_equal(policy.act(obs["image"], obs["features"]), model.predict(obs, deterministic=True)[0])
    one = policy.act(obs["image"][0], obs["features"][0])
    assert isinstance(one, int) and one == model.predict(obs, deterministic=True)[0][0]
    assert policy.metadata["exporter"] == exporter


def test_bf16_model_exports_its_fp32_weights(tmp_path):
    model = make_model("compact", precision="bf16")
    policy = OnboardPolicy(export_onnx(model, tmp_path / "bf16.onnx", exporter="torchscript"))
    reference = make_model("compact")
    reference.policy.load_state_dict(model.policy.state_dict())
    obs = real_obs(16, seed=1)
    np.testing.assert_allclose(
        policy.q_values(obs["image"], obs["features"]), reference.q_values(obs), atol=1e-5, rtol=0
    )
    assert model.precision == "bf16"  # exporting left the model alone


def test_metadata_describes_the_policy(tmp_path):
    model = make_model("compact", n_drones=3)
    policy = OnboardPolicy(export_onnx(model, tmp_path / "m.onnx", exporter="torchscript"))
    meta = policy.metadata
    assert (meta["kind"], meta["algorithm"], meta["net"], meta["n_drones"]) == ("dqn", "MultiAgentDQN", "compact", 3)
    assert meta["observation_space"]["spaces"]["features"]["shape"] == [9]
    assert meta["inputs"] == ["image", "features"] and meta["outputs"] == ["q_values"]
    assert not policy.is_recurrent
    actions, state = policy.predict(real_obs(5, n_drones=3))
    assert actions.shape == (5,) and state is None


def test_drqn_exports_without_importing_its_exporter_first(tmp_path):
    # A fresh interpreter: in this one another test may have imported algorithms.export_drqn already.
    script = textwrap.dedent(
        """
        import sys
        from algorithms.drqn import DRQN
        from algorithms.export import OnboardPolicy, export_onnx
        from algorithms.testing.envs import CueMemorySwarmVecEnv

        assert "algorithms.export_drqn" not in sys.modules
        env = CueMemorySwarmVecEnv(n_envs=1, n_drones=2, seed=0)
        model = DRQN(env, net="compact", seed=0, buffer_size=100, batch_size=16, trace_length=4)
        policy = OnboardPolicy(export_onnx(model, sys.argv[1], exporter="torchscript"))
        print(policy.metadata["kind"], policy.is_recurrent)
        """
    )
    root = pathlib.Path(__file__).resolve().parents[1]
    result = subprocess.run(
        [sys.executable, "-c", script, str(tmp_path / "drqn.onnx")],
        cwd=root,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert result.returncode == 0, result.stderr
    assert result.stdout.split() == ["drqn", "True"]


def test_unknown_models_and_files_are_refused(tmp_path):
    with pytest.raises(TypeError, match="no ONNX exporter for str"):
        export_onnx("not a model", tmp_path / "x.onnx")
    bogus = tmp_path / "bogus.onnx"
    bogus.write_bytes(b"not an onnx graph")
    with pytest.raises(ValueError, match="cannot open"):
        OnboardPolicy(bogus)


class _ToyRecurrentGraph(nn.Module):
    """A DRQN-shaped graph: (image, features, h, c) -> (q_values, h', c')."""

    def __init__(self) -> None:
        super().__init__()
        th.manual_seed(0)
        self.lstm = nn.LSTM(5 + 1, 8)
        self.out = nn.Linear(8, 2)

    def forward(self, image, features, h, c):
        x = th.cat((features, image.mean(dim=(1, 2, 3)).unsqueeze(1)), dim=1).unsqueeze(0)
        y, (h, c) = self.lstm(x, (h, c))
        return self.out(y[0]), h, c


@pytest.mark.parametrize("exporter", EXPORTERS)
def test_recurrent_state_is_carried_and_reset(tmp_path, exporter):
    graph = _ToyRecurrentGraph().eval()
    states = [
        RecurrentState("lstm_h", "lstm_h_out", (1, 8), batch_axis=1),
        RecurrentState("lstm_c", "lstm_c_out", (1, 8), batch_axis=1),
    ]
    example = {
        "image": th.zeros(2, 1, 30, 40),
        "features": th.zeros(2, 5),
        "lstm_h": th.zeros(1, 2, 8),
        "lstm_c": th.zeros(1, 2, 8),
    }
    path = export_module(
        graph,
        example,
        tmp_path / "rec.onnx",
        output_names=["q_values", "lstm_h_out", "lstm_c_out"],
        recurrent_state=states,
        exporter=exporter,
    )
    policy = OnboardPolicy(path)
    assert policy.is_recurrent

    obs = [real_obs(3, seed=s) for s in range(3)]
    h = c = th.zeros(1, 3, 8)
    expected = []
    with th.no_grad():
        for t, o in enumerate(obs):
            if t == 2:  # drone 1 starts a new episode
                h, c = h.clone(), c.clone()
                h[:, 1] = c[:, 1] = 0.0
            q, h, c = graph(th.as_tensor(o["image"], dtype=th.float32), th.as_tensor(o["features"]), h, c)
            expected.append(q.numpy())
    for t, o in enumerate(obs):
        starts = np.array([False, t == 2, False])
        np.testing.assert_allclose(
            policy.q_values(o["image"], o["features"], episode_start=starts), expected[t], atol=1e-5
        )
    with pytest.raises(ValueError, match="batch size changed"):
        policy.q_values(obs[0]["image"][:2], obs[0]["features"][:2])
    policy.reset()
    np.testing.assert_allclose(policy.q_values(obs[0]["image"], obs[0]["features"]), expected[0], atol=1e-5)
