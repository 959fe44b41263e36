"""Learning tests: a short training on each surveillance task closes most of the gap to the heuristic.

Each test trains the compact network on one task for a small budget (30k swarm
steps, ~3600 updates), scores the greedy policy every :data:`SNAPSHOT_EVERY`
swarm steps on :data:`SELECTION_SEEDS` and keeps the best snapshot
(:class:`~algorithms.callbacks.BestSnapshotCallback`), then flies that policy,
a seeded random policy and the hand-written
:class:`~surveillance_env.HeuristicPolicy` on other held-out seeds
(:data:`HELD_OUT_SEEDS`) and compares their mean episode metric (sum over
steps and drones of r1 + r2 + r3 + r4).

The selected policy must close at least :data:`GAP_FRACTION` (0.45) of the gap
between the random and the heuristic policy: the gap is the scale of "what
there is to learn" on these short episodes (~108 on the wildfire, ~100 on the
flood). An untrained network closes 0.21 of it on the wildfire (0.195 on the
flood's earlier terrain; not yet measured on the thesis terrain): it holds one bank, and circling where the drone
starts costs less than drifting away as random flight does. The bar is more
than twice that. Snapshots of one run differ by most of the gap (one run's
evaluations on the selection seeds went 0.12, 0.15, 0.31, 0.77, 0.78, 0.22),
so the last one is a poor summary of a run: the selection, on seeds that the
test then does not use, keeps what the run learned.

Measured on one machine (fractions on the held-out seeds;
``benchmarks/learning_test_margins.py`` regenerates them), on the thesis
terrain for the flood. The first two columns are from before the training
environments drew from per-swarm SeedSequence streams (integer seeds s + e * N
then); the last column is with those streams, the tests' set-up now:

==============  ==================================  ===========  ==========================
test            selected snapshot, seeds 0 / 1       untrained    seed 0, SeedSequence streams
==============  ==================================  ===========  ==========================
wildfire, DQN   0.87 / 0.35                          0.21         passed (not recorded)
flood, DQN      0.52 / (0.53 on the earlier terrain) (0.195)      passed (not recorded)
wildfire, DRQN  0.98 / not measured                  0.21         0.32 at 30k, 0.96 at 45k
==============  ==================================  ===========  ==========================

The DRQN trains for :data:`DRQN_SWARM_STEPS` (45k swarm steps): with the DQN's
30k its seed-0 run on the new streams stayed at 0.32. The flood DQN trains for
45k too (:data:`DQN_SWARM_STEPS`): on an AVX-512 CPU its 30k seed-0 run closed
0.41 of the gap (it passed on the AVX2 machines before), and 45k closed 0.83
there.

The tests train with seed 0. Another CPU rounds float32 differently and the
run then takes another path, as another seed would: at this budget one DQN
seed of two stayed below the bar on the wildfire, so the budget, not the bar,
is what a faster machine should raise first. The DQN tests took 4-6 minutes
each here with other jobs on the 2 cores, the 45k-step DRQN test 11 minutes
alone.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest
from _budgets import LEARNING

from algorithms.callbacks import BestSnapshotCallback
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
#: Snapshot selection evaluates on these, disjoint from the held-out seeds above.
SELECTION_SEEDS = tuple(range(800, 808))
#: The fraction of the random -> heuristic gap the trained policy must close (module docstring).
GAP_FRACTION = 0.45

#: Schedule in swarm steps (SwarmDQNConfig), chosen by measurement for 2 CPU cores.
# Chosen by measurement for 2 CPU cores: frequent target copies matter most (300 in the run; with
# copies every 500 swarm steps the same budget learned only to circle, fraction ~0.1-0.3); 256 every
# 16 swarm steps (the same cost) learned less than 128 every 8 (2 VecEnv steps of 4 swarms); the
# buffer holds the last 25k of the 30k swarm steps; a step size of 2e-3 left 2 seeds of 3 circling,
# 5e-4 was slower on the seed tried.
BUDGET = LEARNING
N_ENVS = 4
#: The DRQN's budget: 1.5 times the DQN's (with 30k swarm steps, training seed 0 closed 0.32 of the gap).
DRQN_SWARM_STEPS = 45_000
#: The DQN's budget per task (module docstring: 30k left the flood at 0.41 on an AVX-512 CPU).
DQN_SWARM_STEPS = {"wildfire": BUDGET["total_swarm_steps"], "flood": 45_000}
#: Swarm steps between two scores of the snapshot selection (6 snapshots, the last one included).
SNAPSHOT_EVERY = 5000

pytestmark = pytest.mark.usefixtures("one_torch_thread")

# An actor flies one episode: observation dict of the swarm -> actions (N,). Built per episode.
Actor = Callable[[dict[str, np.ndarray]], np.ndarray]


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


def training_env(task: str, seed: int = TRAINING_SEED) -> SwarmVecEnv:
    return SwarmVecEnv(task, n_envs=N_ENVS, n_drones=N_DRONES, seed=seed, episode_steps=EPISODE_STEPS)


def train_and_select(task: str, algorithm: type, seed: int = TRAINING_SEED, **kwargs):
    """Train with :data:`BUDGET`, scoring the greedy policy on :data:`SELECTION_SEEDS` every
    :data:`SNAPSHOT_EVERY` swarm steps; return the model with the best snapshot's weights."""
    greedy = greedy_drqn if algorithm is DRQN else greedy_dqn
    schedule = {**BUDGET, **kwargs}
    model = algorithm(training_env(task, seed), net="compact", seed=seed, device="cpu", **schedule)
    selection = BestSnapshotCallback(
        lambda m: float(episode_metrics(task, greedy(m), SELECTION_SEEDS).mean()), SNAPSHOT_EVERY
    )
    model.learn(callback=selection)
    assert model._n_updates > 3000
    assert len(selection.history) == schedule["total_swarm_steps"] // SNAPSHOT_EVERY
    model.policy.load_state_dict(selection.best_state)
    return model, greedy


def gap_closed(task: str, trained: Callable[[int], Actor]) -> tuple[float, str]:
    """Fraction of the random -> heuristic gap the trained actor closes on the held-out seeds."""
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
def test_short_dqn_training_closes_045_of_the_random_to_heuristic_gap(task):
    model, greedy = train_and_select(task, MultiAgentDQN, total_swarm_steps=DQN_SWARM_STEPS[task])
    fraction, summary = gap_closed(task, greedy(model))
    print(summary)
    assert fraction >= GAP_FRACTION, summary


@pytest.mark.slow
def test_short_drqn_training_closes_045_of_the_random_to_heuristic_gap():
    model, greedy = train_and_select("wildfire", DRQN, trace_length=8, total_swarm_steps=DRQN_SWARM_STEPS)
    fraction, summary = gap_closed("wildfire", greedy(model))
    print(summary)
    assert fraction >= GAP_FRACTION, summary
