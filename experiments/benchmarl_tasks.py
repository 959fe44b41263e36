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

from collections.abc import Callable
from typing import Any

from benchmarl.environments import Task, TaskClass
from torchrl.data import Composite
from torchrl.envs import EnvBase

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


__all__ = ["SurveillanceTask", "SurveillanceTaskClass", "get_task"]
