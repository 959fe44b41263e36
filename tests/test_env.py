import numpy as np
import pytest
from pettingzoo.test import parallel_api_test, parallel_seed_test

import surveillance_env
from surveillance_env import HeuristicPolicy, SurveillanceEnv

TASKS = ["wildfire", "flood"]
SHORT = {"wildfire": {"episode_steps": 150}, "flood": {"episode_steps": 250}}


@pytest.mark.parametrize("task", TASKS)
@pytest.mark.parametrize("n", [1, 2, 5])
def test_pettingzoo_parallel_api(task, n):
    env = SurveillanceEnv(task, n_drones=n, **SHORT[task])
    parallel_api_test(env, num_cycles=400)


@pytest.mark.parametrize("task", TASKS)
@pytest.mark.parametrize("n", [1, 2, 5])
def test_pettingzoo_seed_test(task, n):
    parallel_seed_test(lambda: SurveillanceEnv(task, n_drones=n, **SHORT[task]), num_cycles=60)


def _rollout(env, seed, steps, action_seed=0):
    rng = np.random.default_rng(action_seed)
    obs, _ = env.reset(seed=seed)
    out = [obs]
    for _ in range(steps):
        acts = {a: int(rng.integers(2)) for a in env.agents}
        obs, rew, term, trunc, info = env.step(acts)
        out.append((obs, rew, info))
    return out


def _equal(a, b):
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(_equal(a[k], b[k]) for k in a)
    if isinstance(a, (tuple, list)):
        return len(a) == len(b) and all(_equal(x, y) for x, y in zip(a, b))
    if isinstance(a, np.ndarray):
        return a.dtype == b.dtype and np.array_equal(a, b)
    return a == b


@pytest.mark.parametrize("task", TASKS)
def test_same_seed_bit_identical_and_reset_replays_a_fresh_env(task):
    steps = 260  # crosses cell updates of both tasks
    fresh = _rollout(SurveillanceEnv(task, 2), seed=11, steps=steps)
    used = SurveillanceEnv(task, 2)
    _rollout(used, seed=3, steps=120)
    again = _rollout(used, seed=11, steps=steps)
    assert _equal(fresh, again)
    other = _rollout(SurveillanceEnv(task, 2), seed=12, steps=steps)
    assert not _equal(fresh, other)


@pytest.mark.parametrize("task", TASKS)
def test_observation_contract(task):
    env = SurveillanceEnv(task, n_drones=3)
    obs, infos = env.reset(seed=0)
    assert list(obs) == ["drone_0", "drone_1", "drone_2"]
    for o in obs.values():
        assert o["image"].dtype == np.uint8 and o["image"].shape == (1, 30, 40)
        assert o["features"].dtype == np.float32 and o["features"].shape == (9,)
    _, rew, _, _, infos = env.step({a: 0 for a in env.agents})
    for a in env.agents:
        terms = infos[a]["reward_terms"]
        assert terms.shape == (4,) and np.all(terms <= 0)
        assert rew[a] == pytest.approx(terms.sum())
    w = env.world
    assert w.active.shape == (100, 100) and w.active.dtype == bool
    assert w.positions.shape == (3, 2) and w.headings.shape == (3,) and w.banks.shape == (3,)


def test_team_reward_is_the_mean_and_terms_stay_individual():
    ind = SurveillanceEnv("wildfire", 3, reward_scheme="independent")
    team = SurveillanceEnv("wildfire", 3, reward_scheme="team")
    ind.reset(seed=5)
    team.reset(seed=5)
    acts = {"drone_0": 0, "drone_1": 1, "drone_2": 0}
    _, ri, _, _, ii = ind.step(acts)
    _, rt, _, _, it = team.step(acts)
    assert all(rt[a] == pytest.approx(np.mean(list(ri.values()))) for a in rt)
    for a in ri:
        np.testing.assert_array_equal(ii[a]["reward_terms"], it[a]["reward_terms"])


def test_truncation_at_the_time_limit():
    env = SurveillanceEnv("wildfire", 2, episode_steps=30)
    env.reset(seed=0)
    for t in range(30):
        _, _, term, trunc, _ = env.step({a: 1 for a in env.agents})
        assert not any(term.values())
        assert all(trunc.values()) == (t == 29)
    assert env.agents == []
    with pytest.raises(RuntimeError, match="reset"):
        env.step({"drone_0": 0, "drone_1": 0})


def test_bad_input_gets_clear_errors():
    with pytest.raises(ValueError, match="n_drones"):
        SurveillanceEnv("wildfire", n_drones=0)
    with pytest.raises(ValueError, match="unknown task"):
        SurveillanceEnv("earthquake")
    with pytest.raises(ValueError, match="reward_scheme"):
        SurveillanceEnv("wildfire", reward_scheme="greedy")
    with pytest.raises(ValueError, match="windspeed.*wingspan|wingspan.*windspeed"):
        SurveillanceEnv("wildfire", windspeed=3, wingspan=2)
    env = SurveillanceEnv("wildfire", 2)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="drone_1"):
        env.step({"drone_0": 0})
    with pytest.raises(ValueError, match="0 or 1"):
        env.step({"drone_0": 0, "drone_1": 3})
    with pytest.raises(ValueError, match="0 or 1"):
        env.step({"drone_0": 0, "drone_1": -1})
    with pytest.raises(ValueError, match="drone_7"):
        env.step({"drone_0": 0, "drone_1": 1, "drone_7": 0})


def test_params_reach_the_models():
    env = SurveillanceEnv("wildfire", 2, speed_mps=25.0, lambda_bank=0.5, fuel_min=3, fuel_max=4)
    assert env.world.aircraft.params.speed_mps == 25.0
    assert env.world.reward_params.lambda_bank == 0.5
    env.reset(seed=0)
    assert env.world.initial_fuel.max() == 4


def test_registered_names():
    env = surveillance_env.make("wildfire-5drones-v0")
    assert env.n_drones == 5 and env.task == "wildfire"
    assert surveillance_env.make("flood-v0", n_drones=3).n_drones == 3
    assert surveillance_env.make("wildfire-1drone-v0").n_drones == 1
    assert surveillance_env.make("wildfire-12drones-v0").n_drones == 12  # any N, not only those listed
    names = surveillance_env.registered_names()
    assert {"wildfire-v0", "flood-v0", "wildfire-1drone-v0", "flood-1drone-v0", "flood-2drones-v0"} <= set(names)
    assert not any("-1drones-" in n for n in names)
    for name in names:  # every listed name builds the task and the number of drones it says
        task, _, rest = name.partition("-")
        n = int(rest.split("drone")[0]) if "drone" in rest else 2
        env = surveillance_env.make(name)
        assert (env.task, env.n_drones) == (task, n)
        assert surveillance_env.env_name(task, n if "drone" in rest else None) == name
    for bad in ("volcano-v0", "wildfire-1drones-v0", "wildfire-2drone-v0", "wildfire-02drones-v0", "wildfire-v1"):
        # the message lists the valid names
        with pytest.raises(ValueError, match="unknown environment.*wildfire-1drone-v0.*flood-10drones-v0"):
            surveillance_env.make(bad)
    with pytest.raises(ValueError, match="did you mean 'wildfire-1drone-v0'"):
        surveillance_env.make("wildfire-1drones-v0")
    with pytest.raises(ValueError, match="already fixes n_drones"):
        surveillance_env.make("wildfire-2drones-v0", n_drones=3)


def test_action_zero_held_circles_left_through_the_dict_api():
    # SurveillanceEnv's docstring: a positive bank (action 0) turns the drone left, counter-clockwise
    env = SurveillanceEnv("wildfire", 1)
    env.reset(seed=0)
    w = env.world
    w.positions[:] = [[500.0, 500.0]]
    w.headings[:] = [0.0]
    turned, lowest_y = 0.0, np.inf
    for _ in range(150):
        before = w.headings[0]
        env.step({"drone_0": 0})
        step_turn = np.angle(np.exp(1j * (w.headings[0] - before)))
        assert step_turn > 0  # counter-clockwise, every step
        turned += step_turn
        lowest_y = min(lowest_y, w.positions[0, 1])
    assert turned > 2 * np.pi  # more than a full circle in 15 s
    # a left-hand circle flown from heading east stays north of its start line
    assert lowest_y >= 500.0 - 1e-9


def test_heuristic_drives_the_pettingzoo_dict_api_like_the_array_api():
    policy = HeuristicPolicy()
    dict_env, array_env = SurveillanceEnv("wildfire", 3), SurveillanceEnv("wildfire", 3)
    observations, _ = dict_env.reset(seed=4)
    o = array_env.reset_swarm(4)
    seen = set()
    for _ in range(300):
        actions = policy(observations)
        assert list(actions) == dict_env.agents and all(type(a) is int for a in actions.values())
        expected, _ = policy.predict({"image": o.images, "features": o.features})
        assert list(actions.values()) == expected.tolist()
        assert policy.predict(observations)[0] == actions
        observations, rewards, _, _, _ = dict_env.step(actions)
        o, r, _ = array_env.step_swarm(expected)
        assert list(rewards.values()) == r.tolist()
        seen.update(actions.values())
    assert seen == {0, 1}  # it did steer both ways
    with pytest.raises(ValueError, match="PettingZoo observations"):
        policy({"drone_0": np.zeros(3)})


@pytest.mark.parametrize("task", TASKS)
def test_heuristic_beats_random_policy(task):
    steps = 1500
    env = SurveillanceEnv(task, 2)
    scores = {}
    for name in ("heuristic", "random"):
        pol = HeuristicPolicy()
        rng = np.random.default_rng(0)
        total = 0.0
        for seed in (100, 101):
            o = env.reset_swarm(seed)
            for _ in range(steps):
                if name == "heuristic":
                    a, _ = pol.predict({"image": o.images, "features": o.features})
                else:
                    a = rng.integers(0, 2, 2)
                o, _, _ = env.step_swarm(a)
                total += o.reward_terms.sum()
        scores[name] = total
    assert scores["heuristic"] > scores["random"] + 0.1 * abs(scores["random"])


@pytest.mark.parametrize("task", TASKS)
def test_render_rgb_array_and_gif(task, tmp_path):
    from surveillance_env.render import record_episode

    env = SurveillanceEnv(task, 2, render_mode="rgb_array")
    env.reset(seed=0)
    for _ in range(20):
        env.step({a: 0 for a in env.agents})
    img = env.render()
    assert img.dtype == np.uint8 and img.ndim == 3 and img.shape[2] == 3
    assert img.std() > 10  # not a blank picture
    path = record_episode(
        env, HeuristicPolicy(), tmp_path / "ep.gif", seed=1, max_steps=60, frame_every=20, progress=False
    )
    import imageio.v2 as imageio

    frames = imageio.mimread(path)
    assert len(frames) == 4
    assert SurveillanceEnv(task, 2).render() is None
