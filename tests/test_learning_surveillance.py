"""Learning tests: a short training on each surveillance task beats the random policy.

Each test trains the compact network on one task for a small budget (30k swarm
steps, ~3600 updates), then flies the greedy policy, a seeded random policy and
the hand-written :class:`~surveillance_env.HeuristicPolicy` on the same held-out
seeds and compares their mean episode metric (sum over steps and drones of
r1 + r2 + r3 + r4, :class:`~surveillance_env.SwarmVecEnv`'s ``metric``).

The trained policy must close at least :data:`GAP_FRACTION` of the gap between
the random and the heuristic policy: the gap is the scale of "what there is to
learn" on these short episodes (~110 on wildfire, ~100 on the flood) whatever
the episode length. The bar is set above what holding one bank earns: a tight
circle where the drone starts closes 0.21 or 0.32 of the wildfire gap and 0.19
or 0.34 of the flood gap (drifting away from the disaster, as random flight
does, costs more than staying put), and an untrained network acts like one of
those two. The trained policies do better by turning towards what they see.
Measured with this budget on this machine (seeds 900..907 held out):

==============  ==========================  =============================
test            trained, seeds 0 / 1 / 2     no updates, seeds 0 / 1 / 2
==============  ==========================  =============================
wildfire, DQN   0.84 / 0.43 / 0.73           0.21 / 0.21 / 0.21
flood, DQN      0.85 / 0.45 / 0.76           0.19 / 0.19 / 0.19
wildfire, DRQN  0.81 / 0.99 / 0.67           0.21 / 0.21 / 0.32
==============  ==========================  =============================

The tests train with seed 0. Another CPU or library version rounds
differently and the run then takes another path, as a different seed would:
one DQN seed in three landed near 0.45 here, still above the bar. Fewer
updates, or target copies every 500 swarm steps, left the greedy policy
circling in most runs. Each test took 125-165 s here, with one other job on
the 2 cores (up to ~4 minutes when more jobs share them).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest
import torch as th

from algorithms.drqn import DRQN
from algorithms.madqn import MultiAgentDQN
from surveillance_env import HeuristicPolicy, SurveillanceEnv, SwarmVecEnv

N_DRONES = 2
#: 30 s of flight: long enough to reach the disaster from the start square (<= ~420 m away,
#: ~200 steps) and stay over it a while; 100 episodes fit the training budget.
EPISODE_STEPS = 300
TRAINING_SEED = 0
#: Evaluation episodes start from these seeds; training swarms start from TRAINING_SEED + e * N
#: and then draw from their own generators, so these episodes are never seen in training.
HELD_OUT_SEEDS = tuple(range(900, 908))
#: The fraction of the random -> heuristic gap the trained policy must close (module docstring).
GAP_FRACTION = 0.4

#: Schedule in swarm steps (SwarmDQNConfig), chosen by measurement for 2 CPU cores.
BUDGET = dict(
    total_swarm_steps=30_000,
    learning_starts=1000,
    train_every=8,  # 2 VecEnv steps of 4 swarms
    # Frequent target copies matter most here: 300 of them in the run. With copies every
    # 500 swarm steps the same budget learned only to circle (fraction ~0.1-0.3).
    target_update_every=100,
    batch_size=128,  # 256 every 16 swarm steps (the same cost) learned less
    buffer_size=50_000,  # the last 25k of the 30k swarm steps
    exploration_fraction=0.5,
    exploration_final_eps=0.05,
    learning_rate=1e-3,  # 2e-3 left 2 seeds of 3 circling; 5e-4 was slower on the seed tried
)
N_ENVS = 4

# An actor flies one episode: observation dict of the swarm -> actions (N,). Built per episode.
Actor = Callable[[dict[str, np.ndarray]], np.ndarray]


@pytest.fixture(autouse=True)
def _one_thread():
    threads = th.get_num_threads()
    th.set_num_threads(1)
    yield
    th.set_num_threads(threads)


def episode_metrics(task: str, make_actor: Callable[[int], Actor], seeds=HELD_OUT_SEEDS) -> np.ndarray:
    """Episode metric of the actor that ``make_actor(seed)`` returns, one episode per seed."""
    env = SurveillanceEnv(task, n_drones=N_DRONES, episode_steps=EPISODE_STEPS)
    metrics = []
    for seed in seeds:
        obs = env.reset_swarm(seed)
        act = make_actor(seed)
        total, done = 0.0, False
        while not done:
            obs, _, done = env.step_swarm(act({"image": obs.images, "features": obs.features}))
            total += float(obs.reward_terms.sum())
        metrics.append(total)
    env.close()
    return np.asarray(metrics)


def random_actor(seed: int) -> Actor:
    rng = np.random.default_rng(seed)
    return lambda obs: rng.integers(2, size=N_DRONES)


def heuristic_actor(seed: int) -> Actor:
    policy = HeuristicPolicy()
    return lambda obs: policy.predict(obs)[0]


def greedy_dqn(model: MultiAgentDQN) -> Callable[[int], Actor]:
    return lambda seed: lambda obs: model.predict(obs, deterministic=True)[0]


def greedy_drqn(model: DRQN) -> Callable[[int], Actor]:
    def make(seed: int) -> Actor:
        memory: dict[str, object] = {"state": None, "start": np.ones(N_DRONES, dtype=bool)}

        def act(obs: dict[str, np.ndarray]) -> np.ndarray:
            actions, memory["state"] = model.predict(obs, memory["state"], memory["start"], deterministic=True)
            memory["start"] = np.zeros(N_DRONES, dtype=bool)
            return actions

        return act

    return make


def training_env(task: str) -> SwarmVecEnv:
    return SwarmVecEnv(task, n_envs=N_ENVS, n_drones=N_DRONES, seed=TRAINING_SEED, episode_steps=EPISODE_STEPS)


def gap_closed(task: str, trained: Callable[[int], Actor]) -> tuple[float, str]:
    """Fraction of the random -> heuristic gap the trained actor closes, and a summary line."""
    ours = episode_metrics(task, trained).mean()
    rand = episode_metrics(task, random_actor).mean()
    heur = episode_metrics(task, heuristic_actor).mean()
    fraction = float((ours - rand) / (heur - rand))
    summary = (
        f"{task}: trained {ours:.1f}, random {rand:.1f}, heuristic {heur:.1f} "
        f"(fraction of the gap closed {fraction:.2f}, required {GAP_FRACTION})"
    )
    return fraction, summary


@pytest.mark.slow
@pytest.mark.parametrize("task", ["wildfire", "flood"])
def test_short_dqn_training_beats_the_random_policy(task):
    model = MultiAgentDQN(training_env(task), net="compact", seed=TRAINING_SEED, device="cpu", **BUDGET)
    model.learn()
    assert model._n_updates > 3000
    fraction, summary = gap_closed(task, greedy_dqn(model))
    print(summary)
    assert fraction >= GAP_FRACTION, summary


@pytest.mark.slow
def test_short_drqn_training_beats_the_random_policy():
    model = DRQN(training_env("wildfire"), net="compact", seed=TRAINING_SEED, device="cpu", trace_length=8, **BUDGET)
    model.learn()
    assert model._n_updates > 3000
    fraction, summary = gap_closed("wildfire", greedy_drqn(model))
    print(summary)
    assert fraction >= GAP_FRACTION, summary
