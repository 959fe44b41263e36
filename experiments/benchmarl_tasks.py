"""The wildfire and flood as BenchMARL tasks: the field's algorithms (MAPPO, IPPO, QMIX, VDN, ...) on them.

BenchMARL (TorchRL's benchmarking library) runs its algorithms on *tasks*: a
:class:`~benchmarl.environments.TaskClass` that builds the environment and
says what its groups, observations, state and actions are, enumerated by a
:class:`~benchmarl.environments.Task`. :class:`SurveillanceTask` has two
members, ``WILDFIRE`` and ``FLOOD``; their environment is the batched
:class:`surveillance_env.torchrl_env.SwarmTorchEnv` (BenchMARL's
``num_envs`` swarms stepped in one call), so no per-step PettingZoo wrapper
sits between the algorithm and the compiled kernels.

The task config holds :class:`~surveillance_env.SurveillanceEnv`'s settings:
``n_drones`` (default 2), ``reward_scheme``, ``episode_steps`` (default the
thesis's: 5000 for the wildfire, 10000 for the flood) and any environment
parameter, e.g. the camera's ``camera_max_range_m``, and ``global_state`` (default
True; False leaves the state out, for algorithms that do not use it). One group, ``"agents"``,
holds every drone; the observations are the camera image (channels-last, as
BenchMARL's :class:`~benchmarl.models.Cnn` takes it) and the features; the
swarm's global state (``"state"``) feeds centralized critics and QMIX's mixer.

A policy BenchMARL trained flies this package's validation through
:class:`BenchmarlPolicy`, a lockstep adapter (as
:class:`~experiments.lockstep.ModelPolicy` is for the DQN): its deterministic
actions computed in float64, in batches of a fixed number of swarms, so that
validation CSVs are the same on any x86-64 CPU and whichever episodes fly
together.

Needs ``pip install -c constraints.txt -e ".[benchmarl]"``.

Examples
--------
>>> from benchmarl.algorithms import MappoConfig
>>> from benchmarl.experiment import Experiment, ExperimentConfig
>>> from benchmarl.models import CnnConfig, MlpConfig
>>> task = SurveillanceTask.WILDFIRE.get_task(config={"n_drones": 2})
>>> sorted(task.group_map(task.get_env_fun(1, False, 0, "cpu")()))
['agents']

An experiment (here MAPPO, a few frames) is then BenchMARL's own:
``Experiment(task=task, algorithm_config=MappoConfig.get_from_yaml(),
model_config=CnnConfig.get_from_yaml(), critic_model_config=MlpConfig.get_from_yaml(),
seed=0, config=ExperimentConfig.get_from_yaml()).run()``.
"""

from __future__ import annotations

import copy
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import torch
from benchmarl.environments import Task, TaskClass
from tensordict import TensorDict
from torchrl.data import Composite
from torchrl.envs import EnvBase, ExplorationType, set_exploration_type

from surveillance_env.torchrl_env import GROUP, SwarmTorchEnv

#: The settings a task config may hold besides the environment's parameters.
TASK_SETTINGS = ("n_drones", "reward_scheme")


class SurveillanceTaskClass(TaskClass):
    """A BenchMARL task of this package: ``WILDFIRE`` or ``FLOOD`` with its config (module docstring)."""

    @property
    def task(self) -> str:
        return self.name.lower()

    def get_env_fun(
        self, num_envs: int, continuous_actions: bool, seed: int | None, device: Any
    ) -> Callable[[], EnvBase]:
        """A function that builds the task's :class:`SwarmTorchEnv` of ``num_envs`` swarms."""
        if continuous_actions:
            raise ValueError(f"the {self.task} task has discrete actions only (bank left or right)")
        config = dict(self.config)
        return lambda: SwarmTorchEnv(self.task, n_envs=num_envs, seed=seed, device=device, **config)

    def supports_continuous_actions(self) -> bool:
        """False: a drone banks left or right."""
        return False

    def supports_discrete_actions(self) -> bool:
        """True."""
        return True

    def max_steps(self, env: EnvBase) -> int:
        """The episode length (evaluation rollouts fly whole episodes)."""
        return int(env.episode_steps)

    def has_render(self, env: EnvBase) -> bool:
        """False: videos of episodes come from ``surveillance_env.render.record_episode``."""
        return False

    def group_map(self, env: EnvBase) -> dict[str, list[str]]:
        """One group, ``"agents"``, of every drone."""
        return {GROUP: [f"drone_{i}" for i in range(env.n_drones)]}

    def observation_spec(self, env: EnvBase) -> Composite:
        """The drones' observations: image and features."""
        spec = env.full_observation_spec_unbatched.clone()
        if env.global_state:
            del spec["state"]
        return spec

    def info_spec(self, env: EnvBase) -> Composite | None:
        """None: no info entries."""
        return None

    def state_spec(self, env: EnvBase) -> Composite | None:
        """The swarm's global state, or None with ``global_state=False``."""
        if not env.global_state:
            return None
        return Composite({"state": env.full_observation_spec_unbatched["state"].clone()})

    def action_spec(self, env: EnvBase) -> Composite:
        """One action (0 or 1) per drone."""
        return env.full_action_spec_unbatched

    def action_mask_spec(self, env: EnvBase) -> Composite | None:
        """None: both actions are always allowed."""
        return None

    @staticmethod
    def env_name() -> str:
        """``"surveillance"``."""
        return "surveillance"


class SurveillanceTask(Task):
    """The tasks: ``SurveillanceTask.WILDFIRE.get_task(config={...})`` (module docstring)."""

    WILDFIRE = None
    FLOOD = None

    @staticmethod
    def associated_class() -> type[TaskClass]:
        """:class:`SurveillanceTaskClass`."""
        return SurveillanceTaskClass


def get_task(task: str, **config: Any) -> SurveillanceTaskClass:
    """The BenchMARL task ``task`` ("wildfire" or "flood") with ``config`` (module docstring)."""
    try:
        member = SurveillanceTask[task.upper()]
    except KeyError:
        raise ValueError(f"task must be wildfire or flood, got {task!r}") from None
    SwarmTorchEnv(task, n_envs=1, **config)  # an unknown setting or a value out of range fails here, not in a run
    return member.get_task(config=dict(config))


def _to_weight_dtype(module: torch.nn.Module, args: tuple[Any, ...]) -> tuple[Any, ...]:
    return tuple(a.to(module.weight.dtype) if torch.is_tensor(a) and a.is_floating_point() else a for a in args)


def benchmarl_layers(policy: Any) -> Any:
    """The :class:`~experiments.certify.Layers` of a BenchMARL policy's CNN, or None where the certificate cannot run it.

    It can run the network :func:`experiments.benchmarl_runs` trains: BenchMARL's
    :class:`~benchmarl.models.Cnn` with its parameters shared between the drones and
    decentralised, three 3x3 convolutions of stride 2 and padding 1 with ReLU on the one-channel
    image, flattened, the features after them, then dense layers with ReLU and two outputs (the
    logits of MAPPO / IPPO's categorical actor, or QMIX / VDN's two Q-values).
    """
    from benchmarl.models import Cnn

    from experiments.certify import Layers, unsupported_layers

    cnns = [m for m in policy.modules() if isinstance(m, Cnn)]
    if len(cnns) != 1:
        return None
    cnn = cnns[0]
    if not cnn.share_params or cnn.centralised or not (cnn.input_has_agent_dim and cnn.output_has_agent_dim):
        return None
    if len(cnn.image_in_keys) != 1 or len(cnn.tensor_in_keys) > 1:
        return None
    convs, dense = list(cnn.cnn._empty_net), list(cnn.mlp._empty_net)
    conv_at = [k for k, m in enumerate(convs) if isinstance(m, torch.nn.Conv2d)]
    dense_at = [k for k, m in enumerate(dense) if isinstance(m, torch.nn.Linear)]
    kinds = [type(m).__name__ for m in convs], [type(m).__name__ for m in dense]
    if kinds[0] != ["Conv2d", "ReLU"] * 3 + ["SquashDims"] or kinds[1] != ["Linear", "ReLU"] * (len(dense_at) - 1) + [
        "Linear"
    ]:
        return None  # each layer followed by a ReLU, flattened after the last convolution, no activation at the end
    if any(
        (convs[k].kernel_size, convs[k].stride, convs[k].padding, convs[k].dilation, convs[k].groups)
        != ((3, 3), (2, 2), (1, 1), (1, 1), 1)
        for k in conv_at
    ):
        return None
    state = cnn.state_dict()

    def pair(prefix: str, k: int) -> tuple[Any, Any]:
        return state[f"{prefix}.params.{k}.weight"], state[f"{prefix}.params.{k}.bias"]

    if any(f"cnn.params.{k}.weight" not in state for k in conv_at) or any(
        f"mlp.params.{k}.weight" not in state for k in dense_at
    ):
        return None
    from torchrl.modules import QValueModule, SafeProbabilisticModule

    acting = [m for m in policy.modules() if isinstance(m, (QValueModule, SafeProbabilisticModule))]
    if len(acting) != 1 or not (
        isinstance(acting[0], QValueModule) or acting[0].distribution_class is torch.distributions.Categorical
    ):
        return None  # the action is the argmax of the outputs (a categorical's mode, or the greedy Q-value) only then
    *head, out = [pair("mlp", k) for k in dense_at]
    layers = Layers(tuple(pair("cnn", k) for k in conv_at), (), (), tuple(head), out)
    return layers if unsupported_layers(layers) is None else None


class BenchmarlPolicy:
    """A BenchMARL policy flying this package's lockstep episodes (validation, figures): deterministic, float64.

    The policy (``experiment.policy``: the actor of MAPPO / IPPO, the greedy
    Q-network of QMIX / VDN / IQL) is copied once, to the CPU in float64 (the
    caller's module is left as it is), and acts with TorchRL's deterministic
    exploration type: the mode of its action distribution, or the argmax of its
    Q-values, without the exploration noise of training. As for
    :class:`~experiments.lockstep.ModelPolicy`, float64 keeps the actions the
    same on any x86-64 CPU (float32 rounds differently from one CPU to another
    and an action at a near-tie would flip), and the swarms go through the
    network in batches of exactly ``chunk_swarms`` (the last one padded with
    zeros), so a drone's action depends on its own observation only, not on
    which episodes fly with it.

    The float64 actions are computed only where they are needed (``certified=True``, the default, for
    the CNN :func:`experiments.benchmarl_runs` trains, :func:`benchmarl_layers`): as for this package's
    compact network, :class:`experiments.certify.GapCertificate` evaluates every drone in float32 with a
    rigorous bound on the error of the gap between its two outputs (logits or Q-values), and only the
    rows whose gap is not larger go through the float64 network, conv1 and conv2 looked up and every
    layer a compiled float64 loop (:class:`experiments.certify.Float64Lookup`). Their float64 outputs
    may then differ from the padded batches' in float64's last bits, far below any gap an argmax
    could flip on; the actions, and so every episode, are those of ``certified=False`` (tested).

    Parameters
    ----------
    policy : tensordict.nn.TensorDictModule
        Reads ``(agents, observation, image)`` (channels-last) and
        ``(agents, observation, features)``, writes ``(agents, action)``.
    n_drones : int
        The drones of the swarm it was trained for.
    name : str
        Label in results.
    chunk_swarms : int
        Swarms per network call.
    source : str, optional
        Where the policy came from (for the record).
    certified : bool
        Prove most actions from float32 arithmetic (above); False runs every row through the float64
        network in padded batches (the reference). Networks :func:`benchmarl_layers` cannot describe
        always take the reference path.
    """

    Q_DTYPE = "float64"

    def __init__(
        self,
        policy: Any,
        n_drones: int,
        name: str = "benchmarl",
        chunk_swarms: int = 25,
        source: str | None = None,
        certified: bool = True,
    ) -> None:
        from experiments.certify import Float64Lookup, GapCertificate

        if chunk_swarms < 1:
            raise ValueError(f"chunk_swarms must be >= 1, got {chunk_swarms}")
        self.net = copy.deepcopy(policy).to(device="cpu", dtype=torch.float64).eval()
        self.net.requires_grad_(False)
        # BenchMARL's CNN casts its images to float32 before the first convolution: 0/1 pixels, so a cast
        # back to the layer's float64 is exact (and the features come in as float64 already)
        for module in self.net.modules():
            if isinstance(module, (torch.nn.Conv2d, torch.nn.Linear)):
                module.register_forward_pre_hook(_to_weight_dtype)
        self.n_drones = int(n_drones)
        self.name = name
        self.chunk_swarms = int(chunk_swarms)
        self.source = source
        layers = benchmarl_layers(self.net) if certified else None
        self.certificate = GapCertificate(layers) if layers is not None else None
        self.lookup = Float64Lookup(layers) if layers is not None else None  # the float64 outputs of the rows in doubt

    def start(self, episode_seeds: Sequence[int | None], n_drones: int) -> None:
        if n_drones != self.n_drones:
            raise ValueError(f"{self.name} was trained for {self.n_drones} drones, not {n_drones}")

    def act(self, observation: dict[str, np.ndarray]) -> np.ndarray:
        """Actions ``(E * N,)`` for the lockstep observation (rows ``e * N + i``), proven from float32 where it can be."""
        images, features = np.asarray(observation["image"]), np.asarray(observation["features"])
        if len(images) % self.n_drones:
            raise ValueError(f"{len(images)} drone rows are not whole swarms of {self.n_drones}")
        if self.certificate is None:
            return self._float64_actions(images, features)
        from experiments.certify import MARGIN, binary

        gap, bound = self.certificate(images, features)
        actions = np.where(gap > 0, 0, 1).astype(np.int64)
        doubt = np.flatnonzero(~(np.abs(gap) > MARGIN * bound))
        if len(doubt) and binary(images):
            # the float64 network with conv1 and conv2 looked up, in compiled loops: each row its own
            actions[doubt] = np.argmax(self.lookup.outputs(images[doubt], features[doubt]), axis=1)
        elif len(doubt):
            # the doubtful rows, packed into swarms (padded with dark rows): the network acts on each row alone
            n = self.n_drones
            padded = -len(doubt) % n
            img = np.concatenate((images[doubt], np.zeros((padded, *images.shape[1:]), dtype=images.dtype)))
            feat = np.concatenate((features[doubt], np.zeros((padded, *features.shape[1:]), dtype=features.dtype)))
            # in one batch of just these swarms: a padded batch of chunk_swarms would run the whole
            # network on 25 swarms for the one or two rows in doubt at a step
            actions[doubt] = self._float64_actions(img, feat, chunk_swarms=len(img) // n)[: len(doubt)]
        return actions

    def _float64_actions(self, images: np.ndarray, features: np.ndarray, chunk_swarms: int | None = None) -> np.ndarray:
        """The float64 network's actions ``(rows,)``: whole swarms in padded batches of ``chunk_swarms``
        (default :attr:`chunk_swarms`: the reference)."""
        n, c = self.n_drones, self.chunk_swarms if chunk_swarms is None else chunk_swarms
        swarms = len(images) // n
        # (E*N, 1, H, W) -> (E, N, H, W, 1): channels-last, as the task's environment gives it; 0/1 exact
        img = images.reshape(swarms, n, *images.shape[1:]).transpose(0, 1, 3, 4, 2)
        feat = features.reshape(swarms, n, -1)
        chunk_img = np.zeros((c, *img.shape[1:]))
        chunk_feat = np.zeros((c, *feat.shape[1:]))
        actions = np.empty((swarms, n), dtype=np.int64)
        with torch.inference_mode(), set_exploration_type(ExplorationType.DETERMINISTIC):
            for lo in range(0, swarms, c):
                hi = min(lo + c, swarms)
                chunk_img[: hi - lo], chunk_feat[: hi - lo] = img[lo:hi], feat[lo:hi]
                chunk_img[hi - lo :], chunk_feat[hi - lo :] = 0.0, 0.0
                td = TensorDict(
                    {
                        GROUP: {
                            "observation": {
                                "image": torch.from_numpy(chunk_img),
                                "features": torch.from_numpy(chunk_feat),
                            }
                        }
                    },  # fmt: skip
                    batch_size=[c],
                )
                action = self.net(td)[GROUP, "action"]
                if action.shape[-1] == 2 and action.dim() == 3:  # one-hot actions
                    action = action.argmax(-1)
                actions[lo:hi] = action[: hi - lo].numpy()
        return actions.reshape(-1)

    def describe(self) -> dict[str, Any]:
        return {
            "kind": "benchmarl",
            "model": self.source,
            "chunk_swarms": self.chunk_swarms,
            "q_values": f"{self.Q_DTYPE}, cpu",
            # how the float64 actions were obtained (the same actions either way)
            "actions": "float32 with a certified gap, float64 elsewhere" if self.certificate else "float64",
        }


__all__ = ["BenchmarlPolicy", "SurveillanceTask", "SurveillanceTaskClass", "benchmarl_layers", "get_task"]
