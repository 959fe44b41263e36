"""The one episode loop (surveillance_env.rollout) and what is built on it: GIFs, frames, the demo."""

from __future__ import annotations

import numpy as np
import pytest

from surveillance_env import HeuristicPolicy, SurveillanceEnv
from surveillance_env.rollout import FunctionPolicy, PredictPolicy, as_lockstep, rollout

STEPS = 40


def _envs(k: int, task: str = "wildfire", n: int = 2, steps: int = STEPS) -> list[SurveillanceEnv]:
    return [SurveillanceEnv(task, n_drones=n, episode_steps=steps) for _ in range(k)]


@pytest.mark.parametrize("task", ["wildfire", "flood"])
def test_rollout_sums_the_reward_terms_of_a_plain_step_loop_bit_for_bit(task):
    env = SurveillanceEnv(task, n_drones=2, episode_steps=STEPS)
    pol = HeuristicPolicy()
    obs = env.reset_swarm(7)
    terms = np.zeros(4)
    for _ in range(STEPS):
        a, _ = pol.predict({"image": obs.images, "features": obs.features})
        obs, _, done = env.step_swarm(a)
        terms += obs.reward_terms.sum(axis=0)
    result = rollout(_envs(1, task), HeuristicPolicy(), [7])
    assert result.steps == STEPS and done
    np.testing.assert_array_equal(result.reward_terms[0], terms)  # the rollout observes into its batch
    np.testing.assert_array_equal(result.observation["image"], obs.images)
    np.testing.assert_array_equal(result.observation["features"], obs.features)
    assert result.metrics[0] == float(result.reward_terms[0].sum())
    assert (result.reward_terms[0, :3] < 0).all()  # r1..r3 are penalties that every step pays


def test_a_step_observes_into_the_arrays_it_is_given():
    from surveillance_env.world import SwarmObservation

    fresh, into = (SurveillanceEnv("wildfire", n_drones=3, episode_steps=STEPS) for _ in range(2))
    first = fresh.reset_swarm(11)
    into.reset_swarm(11)
    out = SwarmObservation(*(np.full_like(a, 7) for a in first))
    for t in range(STEPS):  # the cell updates (every update_every steps) observe into them too
        actions = np.array([t % 2, 1, 0])
        expected, rewards, _ = fresh.step_swarm(actions)
        got, rewards_into, _ = into.step_swarm(actions, out)
        assert all(g is o for g, o in zip(got, out))
        for g, e in zip(got, expected):
            np.testing.assert_array_equal(g, e)
        np.testing.assert_array_equal(rewards_into, rewards)


def test_episodes_in_lockstep_equal_the_same_episodes_alone():
    seeds = [3, 4, 5]
    together = rollout(_envs(3), HeuristicPolicy(), seeds)
    for e, seed in enumerate(seeds):
        alone = rollout(_envs(1), HeuristicPolicy(), [seed])
        np.testing.assert_array_equal(alone.reward_terms[0], together.reward_terms[e])
    assert len(set(together.metrics.tolist())) == 3  # the seeds do make different episodes


def test_hooks_see_every_step_and_the_last_one_once():
    calls = []
    result = rollout(
        _envs(2),
        HeuristicPolicy(),
        [0, 1],
        max_steps=12,
        hooks=[lambda step, envs, last: calls.append((step, envs[1].world.steps, last))],
    )
    assert result.steps == 12
    assert [c[0] for c in calls] == list(range(13)) and [c[1] for c in calls] == list(range(13))
    assert [c[2] for c in calls] == [False] * 12 + [True]
    assert result.observation["image"].shape == (4, 1, 30, 40)


def test_a_rollout_stops_at_the_end_of_the_episode():
    result = rollout(
        _envs(1, steps=15), FunctionPolicy(lambda obs: np.zeros(len(obs["image"]), np.int64)), [0], max_steps=100
    )
    assert result.steps == 15


def test_policies_of_every_shape_are_accepted():
    class Recurrent:
        """SB3-style predict that counts steps in its state and records episode_start."""

        def __init__(self):
            self.starts = []

        def predict(self, obs, state=None, episode_start=None, deterministic=False):
            assert deterministic  # rollouts fly greedily
            self.starts.append(episode_start.copy())
            state = np.zeros(len(obs["image"])) if state is None else state + 1
            return (state % 2).astype(np.int64), state

    rec = Recurrent()
    wrapped = as_lockstep(rec)
    assert isinstance(wrapped, PredictPolicy)
    rollout(_envs(2), wrapped, [0, 1], max_steps=3)
    assert [s.tolist() for s in rec.starts] == [[True] * 4, [False] * 4, [False] * 4]
    rollout(_envs(2), wrapped, [0, 1], max_steps=1)  # a new rollout starts new episodes
    assert rec.starts[-1].all()
    assert isinstance(as_lockstep(lambda obs: np.zeros(2)), FunctionPolicy)
    lockstep = FunctionPolicy(lambda obs: np.zeros(2))
    assert as_lockstep(lockstep) is lockstep
    with pytest.raises(TypeError, match="no policy"):
        as_lockstep(3)


def test_rollout_rejects_mismatched_environments():
    with pytest.raises(ValueError, match="one seed per environment"):
        rollout(_envs(2), HeuristicPolicy(), [0])
    with pytest.raises(ValueError, match="same number of drones"):
        rollout([*_envs(1, n=2), *_envs(1, n=3)], HeuristicPolicy(), [0, 1])


# -- pictures --------------------------------------------------------------------------------
def _gif_durations(path) -> list[int]:
    from PIL import Image, ImageSequence

    with Image.open(path) as im:
        return [frame.info["duration"] for frame in ImageSequence.Iterator(im)]


@pytest.mark.parametrize("fps", [10, 4])
def test_recorded_gifs_keep_their_frame_duration(tmp_path, fps):
    from surveillance_env.render import frame_delay_ms, record_episode

    env = SurveillanceEnv("wildfire", 2, episode_steps=STEPS)
    path = record_episode(env, HeuristicPolicy(), tmp_path / "ep.gif", seed=1, frame_every=10, fps=fps, progress=False)
    assert frame_delay_ms(fps) == 1000 // fps  # 100 ms and 250 ms: whole GIF units of 10 ms
    assert _gif_durations(path) == [1000 // fps] * 5  # steps 0, 10, 20, 30, 40


def test_frames_carry_a_legend_of_the_map_colours():
    from matplotlib.colors import to_hex
    from matplotlib.figure import Figure

    from surveillance_env import render

    env = SurveillanceEnv("wildfire", 2, episode_steps=STEPS)
    rollout([env], HeuristicPolicy(), [0], max_steps=5)
    ax = Figure().add_subplot()
    render._draw(env, ax)
    legend = {t.get_text(): h for t, h in zip(ax.get_legend().get_texts(), ax.get_legend().legend_handles)}
    assert to_hex(legend["burning"].get_facecolor()) == render._BURNING
    assert to_hex(legend["burned out (no fuel left)"].get_facecolor()) == render._BURNED
    assert "dark" not in ax.get_title()


def test_demo_prints_the_episode_metric(tmp_path, capsys):
    from surveillance_env import demo

    written = demo.main(
        [
            "--out",
            str(tmp_path),
            "--tasks",
            "wildfire",
            "--episode-steps",
            "30",
            "--seed",
            "2",
            "--drones",
            "2",
            "--fps",
            "5",
            "--no-progress",
        ]
    )
    out = capsys.readouterr().out
    expected = rollout(_envs(1, steps=30), HeuristicPolicy(), [2]).metrics[0]
    assert f"episode metric: {expected:.1f}" in out
    gif, png = written
    assert gif.suffix == ".gif" and png.is_file()
    assert set(_gif_durations(gif)) == {200}


@pytest.mark.parametrize("task", ["wildfire", "flood"])
def test_swarms_stepped_together_equal_the_same_swarms_stepped_one_by_one(task, monkeypatch):
    from surveillance_env import _kernels
    from surveillance_env.env import LockstepSwarms
    from surveillance_env.world import SwarmObservation

    calls = []
    step_many = _kernels.step_many
    monkeypatch.setattr(_kernels, "step_many", lambda *a: calls.append(1) or step_many(*a))
    k, n, steps = 3, 3, 60
    params = dict(episode_steps=steps, update_every=20, track_steps=25)
    alone = [SurveillanceEnv(task, n_drones=n, **params) for _ in range(k)]
    together = [SurveillanceEnv(task, n_drones=n, **params) for _ in range(k)]
    firsts = [env.reset_swarm(seed) for env, seed in zip(alone + together, [1, 2, 3] * 2)]
    batch = SwarmObservation(*(np.concatenate(parts) for parts in zip(*firsts[k:])))
    swarms = LockstepSwarms(together, batch)
    assert swarms.fast
    rng = np.random.default_rng(0)
    for t in range(steps):
        actions = rng.integers(0, 2, k * n)
        done = swarms.step(actions)
        for e, env in enumerate(alone):
            obs, _, done_alone = env.step_swarm(actions[e * n : (e + 1) * n])
            for got, expected in zip(swarms.outs[e], obs):
                np.testing.assert_array_equal(got, expected)
            np.testing.assert_array_equal(together[e].world.state, env.world.state)
            np.testing.assert_array_equal(together[e].tracks(), env.tracks())
            assert together[e].world.steps == env.world.steps and together[e].agents == env.agents
        assert done == done_alone == (t == steps - 1)
    assert len(calls) == steps - steps // 20  # one compiled call per step without a cell update


def test_an_invalid_action_in_lockstep_stops_at_its_swarm():
    from surveillance_env.env import LockstepSwarms
    from surveillance_env.world import SwarmObservation

    envs = _envs(3)
    batch = SwarmObservation(
        *(np.concatenate(parts) for parts in zip(*[env.reset_swarm(s) for env, s in zip(envs, [1, 2, 3])]))
    )
    swarms = LockstepSwarms(envs, batch)
    with pytest.raises(ValueError, match=r"action of drone 1 of swarm 1 is 2; actions must be 0 or 1"):
        swarms.step(np.array([0, 1, 1, 2, 0, 0]))
    assert [env.world.steps for env in envs] == [1, 0, 0]  # the swarms before it moved, as one by one
    with pytest.raises(ValueError, match="the batch arrays need 6 rows"):
        LockstepSwarms(envs, SwarmObservation(*(a[:4] for a in batch)))


@pytest.mark.parametrize("task", ["wildfire", "flood"])
def test_episodes_flown_again_from_a_cell_replay_are_the_episodes_bit_for_bit(task, monkeypatch):
    import hashlib

    from surveillance_env.world import CellReplay

    steps, update_every = 60, 20

    def fly(replay, seeds, extra=0):
        """Each episode's maps at its reset and updates, and a digest of all its drones saw and got."""
        envs = [SurveillanceEnv(task, n_drones=2, episode_steps=steps, update_every=update_every) for _ in seeds]
        maps, digests = [], [hashlib.sha256() for _ in seeds]
        for env, seed, digest in zip(envs, seeds, digests):
            env.world.cell_replay = replay
            digest.update(b"".join(a.tobytes() for a in env.reset_swarm(seed)))
            maps.append([env.world.active.copy()])
        rng = np.random.default_rng(4)
        for t in range(steps + extra):  # past the time limit with extra: the world goes on
            actions = rng.integers(0, 2, 2)
            for env, seen, digest in zip(envs, maps, digests):
                obs, rewards = env.step_swarm(actions)[:2] if t < steps else (env.world.step(actions), b"")
                digest.update(b"".join(a.tobytes() for a in obs) + bytes(rewards))
                if (t + 1) % update_every == 0:
                    seen.append(env.world.active.copy())
        return maps, [d.hexdigest() for d in digests], envs

    updates = []
    cls = type(SurveillanceEnv(task).world)
    update_cells = cls.update_cells
    monkeypatch.setattr(cls, "update_cells", lambda self: updates.append(1) or update_cells(self))
    live, seen_live, _ = fly(None, [5, 6])
    per_episode = len(updates) // 2  # the spin-up's and the episode's
    replay = CellReplay()
    recorded, seen_recorded, _ = fly(replay, [5, 6])
    assert replay.recorded == 2 and replay.hits == 0 and len(replay) == 2
    made = len(updates)
    again, seen_again, envs = fly(replay, [6, 5, 7])  # seed 7: not recorded, made by the cell model
    assert replay.hits == 2 and replay.recorded == 3
    assert len(updates) - made == per_episode  # only seed 7's cells were made
    assert seen_live == seen_recorded == [seen_again[1], seen_again[0]]
    for a, b, c in zip(live, recorded, [again[1], again[0]]):
        assert len(a) == len(b) == len(c) == 1 + steps // update_every
        for x, y, z in zip(a, b, c):
            np.testing.assert_array_equal(x, y)
            np.testing.assert_array_equal(x, z)
    assert envs[0].world.n_updates == steps // update_every

    # past the recorded maps: the cell model runs from the episode's start to there, then on
    longer, seen_longer, _ = fly(None, [5], extra=2 * update_every)
    past, seen_past, _ = fly(replay, [5], extra=2 * update_every)
    assert len(past[0]) == len(longer[0]) == 3 + steps // update_every and seen_past == seen_longer
    for x, y in zip(longer[0], past[0]):
        np.testing.assert_array_equal(x, y)


def test_a_cell_replay_keeps_the_bytes_it_is_given_and_names_seeded_generators_only():
    from surveillance_env.world import CellReplay

    world = SurveillanceEnv("wildfire").world
    seeded = np.random.default_rng(3).spawn(1)[0]
    key = CellReplay.key(world, seeded)
    assert key is not None and key == CellReplay.key(world, np.random.default_rng(3).spawn(1)[0])
    assert key != CellReplay.key(world, np.random.default_rng(4).spawn(1)[0])
    assert key != CellReplay.key(SurveillanceEnv("wildfire", update_every=5).world, seeded)
    replay = CellReplay(max_bytes=3000)
    one = (np.zeros(1250, dtype=np.uint8),)
    replay.put(("a",), one)
    replay.put(("b",), one)
    assert replay.get(("a",)) is one  # a is now the most recently used
    replay.put(("c",), one)
    assert len(replay) == 2 and replay.get(("b",)) is None and replay.bytes == 2500
    with pytest.raises(ValueError, match="max_bytes"):
        CellReplay(max_bytes=-1)
