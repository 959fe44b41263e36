"""`SurveillanceEnv`: a PettingZoo parallel environment of a drone swarm over a disaster."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from surveillance_env import _kernels
from surveillance_env._validation import require_int, split_params
from surveillance_env.aircraft import AircraftParams
from surveillance_env.rewards import REWARD_SCHEMES, RewardParams, combine
from surveillance_env.wildfire import WildfireParams, WildfireWorld
from surveillance_env.world import ActiveCellWorld, SwarmObservation

TASKS = ("wildfire", "flood")


def _task_classes(task: str) -> tuple[type, type]:
    if task == "wildfire":
        return WildfireParams, WildfireWorld
    if task == "flood":
        from surveillance_env.flood import FloodParams, FloodWorld

        return FloodParams, FloodWorld
    raise ValueError(f"unknown task {task!r}; choose one of {', '.join(TASKS)}")


def global_states(envs: Sequence[SurveillanceEnv], out: np.ndarray | None = None) -> np.ndarray:
    """The global states of ``envs`` (:meth:`SurveillanceEnv.state`), one row each, float32 (E, 5N + B^2).

    The swarms must share N and B (``state_blocks``); their drones are computed
    in one array operation, their blocks by a compiled loop. ``out``, when
    given, receives them.
    """
    first = envs[0]
    n, size = first.n_drones, first.world.size_m
    if out is None:
        out = np.empty((len(envs), first.state_space.shape[0]), dtype=np.float32)
    kinematics = np.stack([env.world.state for env in envs])  # (E, N, 4): x, y, heading, bank
    drones = out[:, : 5 * n].reshape(len(envs), n, 5)
    drones[..., 0:2] = kinematics[..., 0:2] / size
    drones[..., 2] = np.cos(kinematics[..., 2])
    drones[..., 3] = np.sin(kinematics[..., 2])
    drones[..., 4] = kinematics[..., 3] / first.world.aircraft.max_bank_rad
    for e, env in enumerate(envs):  # the share of active cells per block, row-major
        _kernels.block_shares(env.world.active, env.state_blocks, out[e, 5 * n :])
    return out


class SurveillanceEnv(ParallelEnv):
    """A swarm of N fixed-wing drones learning to keep a disaster in view.

    The drones (agents ``"drone_0"`` .. ``"drone_{N-1}"``, all identical, see
    :class:`~surveillance_env.aircraft.Aircraft`) fly at 20 m/s over a
    1 km x 1 km map of 10 m cells. The map's *active* cells are the points of
    interest: burning cells for ``task="wildfire"``
    (:class:`~surveillance_env.wildfire.WildfireWorld`), cells with more than
    5 cm of water for ``task="flood"`` (:class:`~surveillance_env.flood.FloodWorld`,
    a dam break on eroded Landlab terrain).

    **Actions** (per drone, ``Discrete(2)``, 10 Hz)

    ======  =====================================================
    action  effect
    ======  =====================================================
    0       bank angle +5 deg (clipped at 50 deg): steers left
    1       bank angle -5 deg (clipped at -50 deg): steers right
    ======  =====================================================

    The map has x east and y north, headings are counter-clockwise from east,
    and each step the heading grows by g tan(bank) / v * dt: a **positive bank
    turns the drone left** (counter-clockwise seen from above), a negative one
    right. Action 0 held flies a counter-clockwise circle of radius
    v^2 / (g tan 50 deg) = 34 m (centre on the drone's left), action 1 held the
    clockwise mirror image.

    **Observations** (per drone, a ``Dict``)

    ============  =====================  ================================================
    key           shape, dtype           content
    ============  =====================  ================================================
    ``image``     (1, 30, 40) uint8      down-looking camera: rows = 30 range rings out to
                                         500 m (denser below the drone), columns = 40
                                         azimuths from straight ahead, counter-clockwise;
                                         1 where the nearest cell is active (a narrower
                                         ``camera_fov_deg`` spreads the columns over a
                                         sector centred on the heading, from its right
                                         edge to its left; ``camera_max_range_m`` moves
                                         the outer ring)
    ``features``  (1 + 4(N-1),) float32  own bank / 50 deg; then for every other drone j
                                         in index order: range / 500 m, bearing of j from
                                         own heading / 2 pi, bearing of self from j's
                                         heading / 2 pi (both in (-0.5, 0.5]), bank_j / 50 deg
    ============  =====================  ================================================

    **Rewards** (per drone i, see :mod:`surveillance_env.rewards`):
    r1 = -d_min / 1000 m (distance of the drone's cell to the nearest active cell),
    r2 = -0.2 * inactive cells within 5 cells / (25 pi), r3 = -0.05 (bank / 50 deg)^2,
    r4 = -0.01 sum_j exp(-rho_ij / 20 m). ``reward_scheme="independent"`` gives each
    drone r1 + r2 + r3 + r4; ``"team"`` gives every drone the swarm's mean; ``"team_sum"``
    the swarm's sum. ``infos[agent]["reward_terms"]`` holds that drone's (r1, r2, r3, r4).

    **Episode end**: no terminal states; every drone is truncated after
    ``episode_steps`` steps (5000 = 500 s for wildfire, 10000 = 1000 s for floods).

    Parameters
    ----------
    task : {"wildfire", "flood"}
        The disaster the swarm watches.
    n_drones : int
        N >= 1.
    reward_scheme : {"independent", "team", "team_sum"}
        What each drone is paid (see **Rewards**).
    render_mode : {None, "human", "rgb_array"}
        What :meth:`render` does: nothing, draw in a window, or return a frame.
    track_steps : int
        How many recent positions per drone :meth:`render` draws (>= 1).
    state_blocks : int
        Side, in blocks, of the map summary in the global :meth:`state`
        (default 10: blocks of 10 x 10 cells, 100 m x 100 m); it must divide
        the grid's side (100 cells).
    **params
        Any field of :class:`AircraftParams`, :class:`RewardParams` and the task's
        params (:class:`WildfireParams` or :class:`FloodParams`), e.g.
        ``episode_steps=500`` or ``speed_mps=25``; no name belongs to two of them
        (the drones' ``gravity_mps2`` and the flood's ``flow_gravity_mps2`` are
        distinct). Unknown names and values out of range raise ``ValueError``.

    Examples
    --------
    >>> env = SurveillanceEnv("wildfire", n_drones=2)
    >>> obs, infos = env.reset(seed=0)
    >>> obs["drone_0"]["image"].shape, obs["drone_0"]["features"].shape
    ((1, 30, 40), (5,))
    >>> obs, rewards, terms, truncs, infos = env.step({"drone_0": 0, "drone_1": 1})
    >>> sorted(infos["drone_0"])
    ['reward_terms']

    **Global state** (PettingZoo's :meth:`state` and ``state_space``),
    for centralized training (e.g. :class:`algorithms.qmix.QMIX`'s mixer); the
    drones never see it. A float32 vector of length 5N + B^2 (B =
    ``state_blocks``): for every drone, in index order, x / side, y / side,
    cos(heading), sin(heading), bank / max bank; then the share of active
    cells in each B x B block of the map (row-major, rows from the south).

    >>> env.state().shape, env.state_space.shape
    ((110,), (110,))
    """

    metadata = {
        "name": "surveillance_v0",
        "render_modes": ["human", "rgb_array"],
        "render_fps": 10,
        "is_parallelizable": True,
    }

    def __init__(
        self,
        task: str = "wildfire",
        n_drones: int = 2,
        reward_scheme: str = "independent",
        render_mode: str | None = None,
        track_steps: int = 600,
        state_blocks: int = 10,
        **params: Any,
    ) -> None:
        task_params_cls, world_cls = _task_classes(task)
        if reward_scheme not in REWARD_SCHEMES:
            raise ValueError(f"unknown reward_scheme {reward_scheme!r}; choose one of {', '.join(REWARD_SCHEMES)}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None, 'human' or 'rgb_array', got {render_mode!r}")
        task_kw, aircraft_kw, reward_kw = split_params(params, (task_params_cls, AircraftParams, RewardParams))
        self.task = task
        self.reward_scheme = reward_scheme
        self.render_mode = render_mode
        self.world: ActiveCellWorld = world_cls(
            n_drones,
            params=task_params_cls(**task_kw),
            aircraft=AircraftParams(**aircraft_kw),
            rewards=RewardParams(**reward_kw),
        )
        n = self.world.n_drones
        self.n_drones = n
        self.possible_agents = [f"drone_{i}" for i in range(n)]
        self.agents: list[str] = []
        self._index = {a: i for i, a in enumerate(self.possible_agents)}
        obs_space = spaces.Dict(
            {
                "image": spaces.Box(0, 1, self.world.aircraft.image_shape, dtype=np.uint8),
                "features": spaces.Box(-np.inf, np.inf, (self.world.feature_size,), dtype=np.float32),
            }
        )
        self.observation_spaces = {a: obs_space for a in self.possible_agents}
        self.action_spaces = {a: spaces.Discrete(2) for a in self.possible_agents}
        self._seed_rng = np.random.default_rng()
        self.track_steps = require_int(track_steps, "track_steps", 1)
        self._track = np.full((self.track_steps, n, 2), np.nan)
        self.state_blocks = require_int(state_blocks, "state_blocks", 1)
        side = self.world.active.shape[0]
        if side % self.state_blocks:
            raise ValueError(f"state_blocks must divide the grid's side ({side} cells), got {state_blocks}")
        self.state_space = spaces.Box(-1.0, 1.0, (5 * n + self.state_blocks**2,), dtype=np.float32)
        self._last: SwarmObservation | None = None
        self._fig = None

    def observation_space(self, agent: str) -> spaces.Dict:
        return self.observation_spaces[agent]

    def action_space(self, agent: str) -> spaces.Discrete:
        return self.action_spaces[agent]

    # -- core loop -----------------------------------------------------------------------
    def reset_swarm(self, seed: int | np.random.SeedSequence | None = None) -> SwarmObservation:
        """Array form of :meth:`reset` (no dicts): the world's first observation.

        With a seed (an integer or a ``numpy.random.SeedSequence``), the episode
        is a function of that seed alone; without one,
        it draws from the generator of the last seed given (or from entropy).
        """
        if isinstance(seed, np.random.SeedSequence):
            # a copy: spawning from the caller's object would change what it seeds next time
            seed = np.random.SeedSequence(
                seed.entropy,
                spawn_key=seed.spawn_key,
                pool_size=seed.pool_size,
                n_children_spawned=seed.n_children_spawned,
            )
        if seed is not None:
            self._seed_rng = np.random.default_rng(seed)
        (episode_rng,) = self._seed_rng.spawn(1)
        obs = self.world.reset(episode_rng)
        self._track[:] = np.nan
        self._track[0] = self.world.positions
        self.agents = self.possible_agents[:]
        self._last = obs
        return obs

    def step_swarm(
        self, actions: np.ndarray, out: SwarmObservation | None = None
    ) -> tuple[SwarmObservation, np.ndarray, bool]:
        """Array form of :meth:`step`: (observation, rewards (N,), truncated).

        ``out``: arrays to write the observation into (C-contiguous, of the shapes and dtypes of
        :class:`~surveillance_env.world.SwarmObservation`), returned as it; by default new ones.
        """
        if not self.agents:
            raise RuntimeError("the episode has ended: call reset() before step()")
        obs = self.world.step(actions, out)
        world = self.world
        self._track[world.steps % self.track_steps] = world.state[:, :2]
        self._last = obs
        truncated = world.steps >= world.episode_steps
        if truncated:
            self.agents = []
        scheme = self.reward_scheme
        own = obs.reward_sums  # combine(obs.reward_terms, scheme), without its Python layers
        if scheme == "independent":
            return obs, own, truncated
        # own.mean() and own.sum(), as numpy computes them (add.reduce, then / N)
        if scheme == "team":
            return obs, np.full(self.n_drones, np.add.reduce(own) / self.n_drones), truncated
        if scheme == "team_sum":
            return obs, np.full(self.n_drones, np.add.reduce(own)), truncated
        return obs, combine(obs.reward_terms, scheme), truncated  # raises: unknown scheme

    def state(self) -> np.ndarray:
        """The swarm's global state now (class docstring, **Global state**), float32 (5N + B^2,)."""
        return global_states([self])[0]

    def reset(
        self, seed: int | None = None, options: dict | None = None
    ) -> tuple[dict[str, dict[str, np.ndarray]], dict[str, dict]]:
        obs = self.reset_swarm(seed)
        if self.render_mode == "human":
            self.render()
        return self._obs_dict(obs), {a: {} for a in self.agents}

    def step(self, actions: dict[str, int]):
        agents = self.agents
        if not agents:
            raise RuntimeError("the episode has ended: call reset() before step()")
        try:
            act = np.array([actions[a] for a in agents])
        except KeyError:
            missing = [a for a in agents if a not in actions]
            raise ValueError(f"missing action(s) for {', '.join(missing)}") from None
        except TypeError:
            raise ValueError(f"actions must be a dict agent -> 0 or 1, got {actions!r}") from None
        if len(actions) != len(agents):
            extra = sorted(set(actions) - set(agents))
            raise ValueError(f"actions given for unknown or finished agent(s): {', '.join(map(str, extra))}")
        obs, rewards, truncated = self.step_swarm(act)
        terms = obs.reward_terms
        observations = self._obs_dict(obs, agents)
        reward_d = dict(zip(agents, rewards.tolist()))
        terminations = dict.fromkeys(agents, False)
        truncations = dict.fromkeys(agents, truncated)
        infos = {a: {"reward_terms": terms[i]} for i, a in enumerate(agents)}
        if self.render_mode == "human":
            self.render()
        return observations, reward_d, terminations, truncations, infos

    def _obs_dict(self, obs: SwarmObservation, agents: list[str] | None = None):
        images, features = obs.images, obs.features
        return {
            a: {"image": images[i], "features": features[i]}
            for i, a in enumerate(agents if agents is not None else self.possible_agents)
        }

    # -- rendering -----------------------------------------------------------------------
    def tracks(self) -> np.ndarray:
        """Recent positions, shape (T, N, 2), oldest first (at most ``track_steps``)."""
        steps = self.world.steps
        n_kept = min(steps + 1, self.track_steps)
        idx = (np.arange(steps - n_kept + 1, steps + 1)) % self.track_steps
        return self._track[idx]

    def render(self):
        """Draw the map, the drones and their recent tracks.

        ``rgb_array`` returns an (H, W, 3) uint8 frame; ``human`` shows a window
        (matplotlib). With no render_mode nothing is drawn.
        """
        if self.render_mode is None:
            return None
        from surveillance_env import render as _render

        if self.render_mode == "rgb_array":
            return _render.frame(self)
        self._fig = _render.show(self, self._fig)
        return None

    def close(self) -> None:
        if self._fig is not None:
            import matplotlib.pyplot as plt

            plt.close(self._fig)
            self._fig = None


class LockstepSwarms:
    """Environments flown in lockstep, stepped together by one compiled call where they can be.

    :func:`~surveillance_env.rollout.rollout` steps its E environments through
    this. At a step with no cell update due anywhere, every swarm moves and
    observes in one call of :func:`~surveillance_env._kernels.step_many` (the
    compiled calls of :meth:`SurveillanceEnv.step_swarm`, on the same arrays:
    the same values bit for bit, without E rounds of Python around them);
    every other step, and environments whose worlds split their drones over
    threads, go through :meth:`SurveillanceEnv.step_swarm` one by one.

    Parameters
    ----------
    envs : sequence of SurveillanceEnv
        E environments with N drones each, reset.
    batch : SwarmObservation
        Where the swarms observe: C-contiguous arrays of E * N rows, swarm e's
        drones in rows ``[e * N, (e + 1) * N)`` (:attr:`outs` holds each
        swarm's row views).
    """

    def __init__(self, envs: Sequence[SurveillanceEnv], batch: SwarmObservation) -> None:
        from numba.typed import List

        self.envs = list(envs)
        self.n = n = self.envs[0].n_drones
        e_count = len(self.envs)
        for a in batch:
            if not (a.flags.c_contiguous and a.shape[0] == e_count * n):
                raise ValueError(f"the batch arrays need {e_count * n} rows, C-contiguous")
        self.batch = batch
        #: Each swarm's rows of the batch arrays, where :meth:`SurveillanceEnv.step_swarm` observes.
        self.outs = [SwarmObservation(*(a[e * n : (e + 1) * n] for a in batch)) for e in range(e_count)]
        worlds = [env.world for env in self.envs]
        # the common path only: the step of these classes, drones stepped on one thread
        self.fast = all(
            type(env).step_swarm is SurveillanceEnv.step_swarm
            and type(w).step is ActiveCellWorld.step
            and w.parallel is False
            and w.n_drones == self.n
            for env, w in zip(self.envs, worlds)
        )
        if not self.fast:
            return
        self._actives = [w._active_u8 for w in worlds]  # what the typed list holds: a map replaced at an update
        lists = (
            [w.state for w in worlds],
            [w.consts for w in worlds],
            self._actives,
            [w.aircraft.ranges_m for w in worlds],
            [w._azimuths for w in worlds],
            [w.maps.stacked for w in worlds],
            [env._track for env in self.envs],
        )
        self._lists = tuple(List(arrays) for arrays in lists)
        self._rows = np.zeros(e_count, dtype=np.int64)

    def step(self, actions: np.ndarray) -> bool:
        """Apply ``actions`` (E * N,: 0 or 1, swarm after swarm); True when the episodes have ended."""
        envs, n = self.envs, self.n
        fast = (
            self.fast
            and type(actions) is np.ndarray
            and actions.dtype.kind in "iub"
            and actions.shape == (len(envs) * n,)
        )
        if fast:
            actives, rows = self._lists[2], self._rows
            for e, env in enumerate(envs):
                w = env.world
                if not env.agents or (w.steps + 1) % w.update_every == 0:
                    fast = False
                    break
                if w._active_u8 is not self._actives[e]:  # a map replaced (at an update)
                    self._actives[e] = actives[e] = w._active_u8
                rows[e] = (w.steps + 1) % env.track_steps
        if not fast:
            done = False
            for e, env in enumerate(envs):
                _, _, done = env.step_swarm(actions[e * n : (e + 1) * n], self.outs[e])
            return done
        ints = actions if actions.dtype == np.int64 else actions.astype(np.int64)
        bad = _kernels.step_many(ints, *self._lists, self._rows, *self.batch)  # the lists in step_many's order
        done = False
        for e in range(len(envs) if bad < 0 else bad // n):  # what step_swarm does after the compiled call
            env = envs[e]
            w = env.world
            w.steps += 1
            env._last = self.outs[e]
            if w.steps >= w.episode_steps:
                env.agents = []
                done = True
        if bad >= 0:
            raise ValueError(
                f"action of drone {bad % n} of swarm {bad // n} is {actions[bad].item()!r}; actions must be 0 or 1"
            )
        return done
