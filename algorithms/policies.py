"""Networks for the swarm's shared Q-function (DQN and DRQN).

Every drone sees a Dict observation ``{"image": (1, 30, 40) uint8 in {0, 1},
"features": (1 + 4(N-1),) float32}``. :class:`ImageFeatureExtractor` embeds it
with two branches (a CNN on the image, an MLP on the features) and concatenates
the embeddings; a head of fully connected layers (:data:`HEAD_SIZES`) maps the
embedding to one Q-value per action.

Two networks are offered (``net=``):

``"thesis"``
    The reference code of the 2019 thesis. Image branch: 3 x [conv 64 3x3
    'same', ReLU, max-pool 2x2 stride 2], flatten, FC 500, FC 100. Feature
    branch: 5 x FC 100. Concatenation (200), head FC 200, FC 200, linear to the
    Q-values; ReLU after every hidden layer. 726,898 parameters for N = 2.
    (Each conv block runs as conv, pool, ReLU: the same numbers, less work.)
``"compact"``
    A cheap stand-in for 2-CPU runs: 3 x [conv 3x3 stride 2, ReLU] with 16, 32,
    32 channels, flatten, FC 64; features 2 x FC 64; head FC 64, FC 64.
    72,162 parameters for N = 2 and ~23x fewer multiply-adds per sample.

Images are fed as they are (a 1 in the image is 1.0 at the network input):
SB3 would divide ``uint8`` image spaces by 255, so the policies here always set
``normalize_images=False``.

Precision (``precision=``): ``"fp32"`` or ``"bf16"``. With ``"bf16"`` the
extractor and the hidden layers run under :func:`torch.autocast` with
bfloat16 and the convolutions use the channels-last memory format (how the
AMX / AVX512-BF16 units of x86 CPUs and the tensor cores of GPUs get used);
the final linear layer runs in fp32 so that the Q-values themselves are not
rounded to bf16, whose 8 significant bits give a resolution of 0.25 at
Q = -50, coarser than the gap between the two actions' values can be. The
hidden activations are still bf16: prefer fp32 where speed allows. Weights
and optimizer state stay fp32.

The DRQN (``algorithms.drqn``) reuses :class:`ImageFeatureExtractor` and
:data:`HEAD_SIZES`: it keeps every head layer but the last and replaces the
last hidden layer by an LSTM.
"""

from __future__ import annotations

import contextlib
from typing import Any

import torch as th
from gymnasium import spaces
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from stable_baselines3.common.type_aliases import PyTorchObs, Schedule
from stable_baselines3.dqn.policies import DQNPolicy, QNetwork
from torch import nn

NET_NAMES: tuple[str, ...] = ("thesis", "compact")
PRECISIONS: tuple[str, ...] = ("fp32", "bf16")

#: Hidden layer sizes of the head (after the concatenated embedding), per net.
#: The DRQN replaces the last of them by an LSTM.
HEAD_SIZES: dict[str, tuple[int, ...]] = {
    "thesis": (200, 200),  # reference code: FC 200, FC 200
    "compact": (64, 64),
}

IMAGE_KEY = "image"
FEATURES_KEY = "features"


def check_net(net: str) -> str:
    """Return ``net`` if it names a network, else raise a ``ValueError``."""
    if net not in NET_NAMES:
        raise ValueError(f"net must be one of {NET_NAMES}, got {net!r}")
    return net


def check_precision(precision: str) -> str:
    """Return ``precision`` if it is supported, else raise a ``ValueError``."""
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {PRECISIONS}, got {precision!r}")
    return precision


def head_sizes(net: str) -> tuple[int, ...]:
    """Hidden layer sizes of the Q head of ``net`` (see :data:`HEAD_SIZES`)."""
    return HEAD_SIZES[check_net(net)]


def autocast(precision: str, device: th.device | str) -> contextlib.AbstractContextManager[Any]:
    """Context manager for the forward pass at ``precision``.

    ``"bf16"`` gives :func:`torch.autocast` with bfloat16 on ``device``'s type
    (``"cpu"`` or ``"cuda"``); ``"fp32"`` gives a no-op context.
    """
    if check_precision(precision) == "fp32":
        return contextlib.nullcontext()
    return th.autocast(device_type=th.device(device).type, dtype=th.bfloat16)


def mlp(in_dim: int, sizes: tuple[int, ...] | list[int], activation: type[nn.Module] = nn.ReLU) -> nn.Sequential:
    """``Linear -> activation`` for each size in ``sizes`` (empty: identity)."""
    layers: list[nn.Module] = []
    for size in sizes:
        layers += [nn.Linear(in_dim, size), activation()]
        in_dim = size
    return nn.Sequential(*layers)


def _thesis_image_branch(in_channels: int) -> nn.Sequential:
    layers: list[nn.Module] = []
    channels = in_channels
    for _ in range(3):
        # The reference order is conv, ReLU, pool. ReLU is monotonic, so pooling first gives
        # bit-identical outputs and gradients while the ReLU touches 4x fewer values
        # (the image branch's forward + backward at batch 2000 gets ~20% faster in bf16).
        layers += [
            nn.Conv2d(channels, 64, kernel_size=3, padding="same"),
            # TF's default 'valid' pooling: odd sizes are floored (30x40 -> 15x20 -> 7x10 -> 3x5).
            nn.MaxPool2d(kernel_size=2, stride=2),
            nn.ReLU(),
        ]
        channels = 64
    return nn.Sequential(*layers, nn.Flatten())


def _compact_image_branch(in_channels: int) -> nn.Sequential:
    layers: list[nn.Module] = []
    channels = in_channels
    for out_channels in (16, 32, 32):
        layers += [nn.Conv2d(channels, out_channels, kernel_size=3, stride=2, padding=1), nn.ReLU()]
        channels = out_channels
    return nn.Sequential(*layers, nn.Flatten())


# Per net: image CNN builder, FC sizes after the CNN, FC sizes of the feature branch.
_BRANCHES = {
    "thesis": (_thesis_image_branch, (500, 100), (100,) * 5),
    "compact": (_compact_image_branch, (64,), (64, 64)),
}


def _check_observation_space(observation_space: spaces.Space) -> tuple[spaces.Box, spaces.Box]:
    if not isinstance(observation_space, spaces.Dict):
        raise ValueError(
            f"expected a Dict observation space with {IMAGE_KEY!r} and {FEATURES_KEY!r}, got {observation_space}"
        )
    missing = {IMAGE_KEY, FEATURES_KEY} - set(observation_space.spaces)
    if missing:
        raise ValueError(f"observation space lacks key(s) {sorted(missing)}: {observation_space}")
    image, features = observation_space[IMAGE_KEY], observation_space[FEATURES_KEY]
    if not isinstance(image, spaces.Box) or len(image.shape) != 3:
        raise ValueError(f"{IMAGE_KEY!r} must be a Box of shape (channels, rows, columns), got {image}")
    if not isinstance(features, spaces.Box) or len(features.shape) != 1:
        raise ValueError(f"{FEATURES_KEY!r} must be a 1-D Box, got {features}")
    return image, features


class ImageFeatureExtractor(BaseFeaturesExtractor):
    """Two-branch embedding of a drone's ``{"image", "features"}`` observation.

    Parameters
    ----------
    observation_space : gymnasium.spaces.Dict
        With ``"image"``, a Box of shape (channels, rows, columns), and
        ``"features"``, a 1-D Box.
    net : {"thesis", "compact"}
        Which architecture (module docstring).
    channels_last : bool
        Store the convolution weights and feed the image in the channels-last
        memory format (faster with bf16 on AMX CPUs and tensor cores).

    Attributes
    ----------
    image_net, feature_net : nn.Sequential
        The two branches; ``features_dim = image_dim + feature_dim``.
    image_dim, feature_dim : int
        Output sizes of the branches.

    Notes
    -----
    The input is used as given: SB3's ``preprocess_obs`` must not rescale it,
    so build policies with ``normalize_images=False`` (the policies of this
    package do).
    """

    def __init__(self, observation_space: spaces.Dict, net: str = "thesis", channels_last: bool = False) -> None:
        image_space, features_space = _check_observation_space(observation_space)
        make_cnn, image_fc, feature_fc = _BRANCHES[check_net(net)]
        super().__init__(observation_space, features_dim=image_fc[-1] + feature_fc[-1])
        self.net = net
        self.channels_last = bool(channels_last)

        cnn = make_cnn(image_space.shape[0])
        with th.no_grad():
            n_flat = cnn(th.zeros((1, *image_space.shape))).shape[1]
        self.image_net = nn.Sequential(*cnn, *mlp(n_flat, image_fc))
        self.feature_net = mlp(features_space.shape[0], feature_fc)
        self.image_dim = image_fc[-1]
        self.feature_dim = feature_fc[-1]
        if self.channels_last:
            self.image_net.to(memory_format=th.channels_last)

    def forward(self, observations: dict[str, th.Tensor]) -> th.Tensor:
        image = observations[IMAGE_KEY]
        if self.channels_last:
            image = image.contiguous(memory_format=th.channels_last)
        return th.cat((self.image_net(image), self.feature_net(observations[FEATURES_KEY])), dim=1)


class SwarmQNetwork(QNetwork):
    """SB3's :class:`QNetwork` with a precision mode (module docstring).

    Under ``precision="bf16"`` the features extractor and hidden layers run
    in bfloat16 autocast; the output layer and the returned Q-values are fp32.
    """

    def __init__(self, *args: Any, precision: str = "fp32", **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.precision = check_precision(precision)

    def forward(self, obs: PyTorchObs) -> th.Tensor:
        *hidden, output = self.q_net
        with autocast(self.precision, self.device):
            x = self.extract_features(obs, self.features_extractor)
            for layer in hidden:
                x = layer(x)
        return output(x.float())

    def _get_constructor_parameters(self) -> dict[str, Any]:
        return {**super()._get_constructor_parameters(), "precision": self.precision}


class SwarmDQNPolicy(DQNPolicy):
    """Q-network and target network for a parameter-shared swarm.

    :class:`DQNPolicy` with :class:`ImageFeatureExtractor`, the head of
    :data:`HEAD_SIZES` and no image rescaling.

    Parameters
    ----------
    observation_space, action_space, lr_schedule
        As in SB3.
    net : {"thesis", "compact"}
        Architecture (module docstring).
    precision : {"fp32", "bf16"}
        Forward-pass precision; ``"bf16"`` also turns on channels-last.
    net_arch : list of int, optional
        Head sizes; default ``HEAD_SIZES[net]``.
    **kwargs
        Passed to :class:`DQNPolicy` (``optimizer_class``, ``optimizer_kwargs``, ...).
    """

    def __init__(
        self,
        observation_space: spaces.Dict,
        action_space: spaces.Discrete,
        lr_schedule: Schedule,
        net: str = "thesis",
        precision: str = "fp32",
        net_arch: list[int] | None = None,
        **kwargs: Any,
    ) -> None:
        self.net = check_net(net)
        self.precision = check_precision(precision)
        for key in ("features_extractor_class", "normalize_images"):
            if key in kwargs:
                raise ValueError(f"SwarmDQNPolicy fixes {key}; choose the network with net= instead")
        extractor_kwargs = {
            "net": net,
            "channels_last": precision == "bf16",
            **(kwargs.pop("features_extractor_kwargs", None) or {}),
        }
        super().__init__(
            observation_space,
            action_space,
            lr_schedule,
            net_arch=list(head_sizes(net)) if net_arch is None else list(net_arch),
            features_extractor_class=ImageFeatureExtractor,
            features_extractor_kwargs=extractor_kwargs,
            normalize_images=False,
            **kwargs,
        )

    def make_q_net(self) -> SwarmQNetwork:
        net_args = self._update_features_extractor(self.net_args, features_extractor=None)
        return SwarmQNetwork(**net_args, precision=self.precision).to(self.device)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(net=self.net, precision=self.precision)
        # Fixed by this class: passing them back would be rejected.
        data.pop("features_extractor_class", None)
        data.pop("normalize_images", None)
        return data


def count_parameters(module: nn.Module) -> int:
    """Number of trainable parameters of ``module``."""
    return sum(p.numel() for p in module.parameters() if p.requires_grad)


__all__ = [
    "FEATURES_KEY",
    "HEAD_SIZES",
    "IMAGE_KEY",
    "NET_NAMES",
    "PRECISIONS",
    "ImageFeatureExtractor",
    "SwarmDQNPolicy",
    "SwarmQNetwork",
    "autocast",
    "check_net",
    "check_precision",
    "count_parameters",
    "head_sizes",
    "mlp",
]
