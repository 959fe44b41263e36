"""The tests' training schedules, in one table: a row per schedule (swarm steps, SB3-free units).

:func:`schedule` names the six numbers every schedule sets, in the order of
:data:`SCHEDULE_KEYS`; a row adds what else it changes.
"""

from __future__ import annotations

from typing import Any

#: What every schedule sets, in order: the budget, the warm-up, the update and target periods
#: (swarm steps), the batch and the replay buffer (transitions).
SCHEDULE_KEYS = (
    "total_swarm_steps",
    "learning_starts",
    "train_every",
    "target_update_every",
    "batch_size",
    "buffer_size",
)


def schedule(*numbers: int, **more: Any) -> dict[str, Any]:
    """A schedule from the six numbers of :data:`SCHEDULE_KEYS` and other settings."""
    if len(numbers) != len(SCHEDULE_KEYS):
        raise TypeError(f"a schedule takes {len(SCHEDULE_KEYS)} numbers ({', '.join(SCHEDULE_KEYS)})")
    return {**dict(zip(SCHEDULE_KEYS, numbers)), **more}


_FAST = dict(exploration_fraction=0.5, exploration_final_eps=0.05, learning_rate=1e-3)
# -- the learning tests (tests/test_drqn.py, test_madqn.py, test_qmix.py, test_learning_surveillance.py)
MEMORY_TASK = schedule(2000, 400, 8, 200, 256, 20_000, **_FAST)
CORRIDOR_TASK = schedule(
    6000, 500, 4, 200, 64, 20_000, exploration_fraction=0.3, exploration_final_eps=0.02, learning_rate=1e-3, gamma=0.9
)
TWO_STEP = schedule(
    2400,
    100,
    8,
    200,
    64,
    4000,
    net="compact",
    exploration_initial_eps=1.0,
    exploration_final_eps=1.0,
    learning_rate=2e-3,
)
LEARNING = schedule(30_000, 1000, 8, 100, 128, 50_000, **_FAST)
QMIX_SMALL = schedule(200, 40, 8, 40, 32, 800, net="compact")
# -- checkpoints and runs (tests/test_checkpoint.py, test_runs.py, test_sweep.py); the checkpoint
#    schedule's buffer is smaller than the run, so that it wraps around before the end
CHECKPOINT = schedule(300, 60, 10, 40, 16, 400)
RUN = schedule(400, 100, 10, 40, 32, 1000, n_envs=2, episode_steps=60, eval_every=150, eval_episodes=2)
SWEEP_RUN = schedule(200, 60, 10, 40, 16, 500, n_envs=2, episode_steps=40, eval_every=100, eval_episodes=2)


# A training budget of seconds: short episodes, few steps, small batches.
TINY = [
    "--total-swarm-steps",
    "240",
    "--episode-steps",
    "40",
    "--learning-starts",
    "80",
    "--n-envs",
    "2",
    "--batch-size",
    "32",
    "--buffer-size",
    "2000",
    "--train-every",
    "16",
    "--target-update-every",
    "64",
]
