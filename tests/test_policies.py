"""The networks of algorithms.policies: layer sizes, input scaling, precision."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from torch import nn

from algorithms.policies import (
    HEAD_SIZES,
    NET_NAMES,
    ImageFeatureExtractor,
    SwarmDQNPolicy,
    autocast,
    count_parameters,
    head_sizes,
)

pytestmark = pytest.mark.usefixtures("one_torch_thread")


REAL_IMAGE = (1, 30, 40)


def swarm_space(n_drones: int = 2, image_high: int = 1) -> spaces.Dict:
    return spaces.Dict(
        {
            "image": spaces.Box(0, image_high, REAL_IMAGE, np.uint8),
            "features": spaces.Box(-np.inf, np.inf, (1 + 4 * (n_drones - 1),), np.float32),
        }
    )


def make_policy(net: str = "thesis", precision: str = "fp32", n_drones: int = 2, **kwargs) -> SwarmDQNPolicy:
    return SwarmDQNPolicy(
        swarm_space(n_drones, **kwargs), spaces.Discrete(2), lambda _: 1e-3, net=net, precision=precision
    )


def layers(module: nn.Module, kind: type[nn.Module]) -> list[nn.Module]:
    return [m for m in module.modules() if isinstance(m, kind)]


def test_thesis_net_layers_and_parameter_count():
    q_net = make_policy("thesis").q_net
    extractor = q_net.features_extractor
    convs = layers(extractor.image_net, nn.Conv2d)
    assert [(c.in_channels, c.out_channels, c.kernel_size, c.padding) for c in convs] == [
        (1, 64, (3, 3), "same"),
        (64, 64, (3, 3), "same"),
        (64, 64, (3, 3), "same"),
    ]
    pools = layers(extractor.image_net, nn.MaxPool2d)
    assert [(p.kernel_size, p.stride) for p in pools] == [(2, 2)] * 3
    # 30x40 -> 15x20 -> 7x10 -> 3x5, times 64 channels = 960
    assert [(fc.in_features, fc.out_features) for fc in layers(extractor.image_net, nn.Linear)] == [
        (960, 500),
        (500, 100),
    ]
    assert [(fc.in_features, fc.out_features) for fc in layers(extractor.feature_net, nn.Linear)] == [
        (5, 100),
        *[(100, 100)] * 4,
    ]
    assert extractor.features_dim == 200
    assert [(fc.in_features, fc.out_features) for fc in layers(q_net.q_net, nn.Linear)] == [
        (200, 200),
        (200, 200),
        (200, 2),
    ]
    assert len(layers(q_net, nn.ReLU)) == 3 + 2 + 5 + 2  # after every hidden layer
    assert count_parameters(q_net) == 726_898  # "~0.73 M parameters for N = 2"


def test_pooling_before_relu_equals_the_reference_order():
    th.manual_seed(0)
    ours = make_policy("thesis").q_net.features_extractor.image_net[:9]  # the 3 conv blocks
    reference = nn.Sequential(*[m for i in range(3) for m in (ours[3 * i], nn.ReLU(), nn.MaxPool2d(2, 2))])
    x = (th.rand(8, 1, 30, 40) < 0.3).float().requires_grad_()
    y_ours, y_ref = ours(x), reference(x)
    assert th.equal(y_ours, y_ref)
    (g_ours,) = th.autograd.grad(y_ours.sum(), x)
    (g_ref,) = th.autograd.grad(y_ref.sum(), x)
    assert th.equal(g_ours, g_ref)


def test_parameter_count_grows_with_the_swarm_only_in_the_first_feature_layer():
    two, three = (count_parameters(make_policy("thesis", n_drones=n).q_net) for n in (2, 3))
    assert three - two == 4 * 100


def test_compact_net_is_much_smaller():
    compact = make_policy("compact").q_net
    assert compact.features_extractor.features_dim == 128
    assert count_parameters(compact) < 0.15 * 726_898
    assert [fc.out_features for fc in layers(compact.q_net, nn.Linear)] == [*HEAD_SIZES["compact"], 2]


def test_head_sizes_cover_every_net():
    assert set(HEAD_SIZES) == set(NET_NAMES)
    assert head_sizes("thesis") == (200, 200)
    with pytest.raises(ValueError, match="net must be one of"):
        head_sizes("resnet")


@pytest.mark.parametrize("image_high", [1, 255])
def test_a_one_in_the_image_is_one_at_the_network_input(image_high):
    # With high=255 the space is an SB3 "image" space that SB3 would divide by 255.
    policy = make_policy("compact", image_high=image_high)
    seen = {}
    first_conv = policy.q_net.features_extractor.image_net[0]

    def record_input(module, args, output):
        seen["x"] = args[0]

    first_conv.register_forward_hook(record_input)
    obs = {"image": np.ones((1, 1, 30, 40), np.uint8), "features": np.zeros((1, 5), np.float32)}
    policy.predict(obs, deterministic=True)
    assert seen["x"].dtype == th.float32
    assert th.all(seen["x"] == 1.0)


@pytest.mark.parametrize("net", NET_NAMES)
def test_bf16_is_close_to_fp32_and_returns_fp32(net, random_obs):
    fp32, bf16 = make_policy(net, "fp32"), make_policy(net, "bf16")
    bf16.load_state_dict(fp32.state_dict())
    obs_np = random_obs(32, REAL_IMAGE)
    obs, _ = fp32.obs_to_tensor(obs_np)
    with th.no_grad():
        q32, q16 = fp32.q_net(obs), bf16.q_net(obs)
    assert q16.dtype == th.float32
    scale = q32.abs().max().item()
    assert th.allclose(q16, q32, atol=0.05 * scale + 1e-3)
    conv = layers(bf16.q_net, nn.Conv2d)[1]
    assert conv.weight.is_contiguous(memory_format=th.channels_last)
    assert bf16.predict(obs_np, deterministic=True)[0].shape == (32,)


def test_bf16_trains_with_fp32_weights(random_obs):
    policy = make_policy("compact", "bf16")
    obs, _ = policy.obs_to_tensor(random_obs(16, REAL_IMAGE))
    loss = policy.q_net(obs).pow(2).mean()
    loss.backward()
    grads = [p.grad for p in policy.q_net.parameters()]
    assert all(g is not None and g.dtype == th.float32 and th.isfinite(g).all() for g in grads)


def test_autocast_contexts():
    with autocast("fp32", "cpu"):
        assert (th.ones(2, 2) @ th.ones(2, 2)).dtype == th.float32
    with autocast("bf16", "cpu"):
        assert (th.ones(2, 2) @ th.ones(2, 2)).dtype == th.bfloat16
    with pytest.raises(ValueError, match="precision"):
        autocast("fp16", "cpu")


def test_extractor_rejects_other_observation_spaces():
    with pytest.raises(ValueError, match="Dict observation space"):
        ImageFeatureExtractor(spaces.Box(0, 1, (1, 30, 40), np.uint8))
    with pytest.raises(ValueError, match="lacks"):
        ImageFeatureExtractor(spaces.Dict({"image": spaces.Box(0, 1, (1, 30, 40), np.uint8)}))


def test_policy_rejects_a_features_extractor_override():
    with pytest.raises(ValueError, match="fixes normalize_images"):
        SwarmDQNPolicy(swarm_space(), spaces.Discrete(2), lambda _: 1e-3, normalize_images=True)
