"""The tasks in TorchRL and BenchMARL: the batched environment's specs and episodes, and a few frames of training."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

torchrl = pytest.importorskip("torchrl", reason='the benchmarl extra is not installed: pip install -e ".[benchmarl]"')
import torch  # noqa: E402
from tensordict import TensorDict  # noqa: E402

from surveillance_env import SurveillanceEnv  # noqa: E402
from surveillance_env.torchrl_env import GROUP, SwarmTorchEnv  # noqa: E402
from surveillance_env.vec_env import training_streams  # noqa: E402

TASKS = ("wildfire", "flood")


@pytest.mark.parametrize("task", TASKS)
def test_the_batched_environment_passes_torchrls_spec_check(task):
    from torchrl.envs.utils import check_env_specs

    env = SwarmTorchEnv(task, n_envs=2, n_drones=3, episode_steps=12, seed=0)
    check_env_specs(env)
    assert env.batch_size == torch.Size([2])
    assert env.full_action_spec_unbatched[GROUP, "action"].shape == torch.Size([3])
    assert env.observation_spec[GROUP, "observation", "image"].shape == torch.Size([2, 3, 30, 40, 1])
    bare = SwarmTorchEnv(task, n_envs=2, n_drones=1, episode_steps=12, seed=0, global_state=False, channels_last=False)
    check_env_specs(bare)
    assert "state" not in bare.observation_spec.keys()
    assert bare.observation_spec[GROUP, "observation", "image"].shape == torch.Size([2, 1, 1, 30, 40])


class _Table:
    """A policy of fixed random actions, one per step and drone, whatever the observation."""

    def __init__(self, n_envs: int, n_drones: int, steps: int) -> None:
        self.actions = np.random.default_rng(7).integers(0, 2, (steps, n_envs, n_drones))
        self.step = 0

    def __call__(self, td: TensorDict) -> TensorDict:
        td.set((GROUP, "action"), torch.from_numpy(self.actions[self.step]))
        self.step += 1
        return td


@pytest.mark.parametrize("task", TASKS)
def test_its_episodes_are_those_of_surveillance_env_for_the_same_seed(task):
    """Through an automatic reset: every swarm's second episode is drawn from its stream too."""
    n_envs, n_drones, length, steps = 2, 2, 9, 20
    env = SwarmTorchEnv(task, n_envs=n_envs, n_drones=n_drones, episode_steps=length, seed=3)
    policy = _Table(n_envs, n_drones, steps)
    td = env.rollout(steps, policy=policy, break_when_any_done=False)
    for e, stream in enumerate(training_streams(3, n_envs)):
        ref = SurveillanceEnv(task, n_drones=n_drones, episode_steps=length)
        obs, done = ref.reset_swarm(stream), False
        for t in range(steps):
            if done:
                obs = ref.reset_swarm()  # the next episode of the swarm's generator
            image = td[GROUP, "observation", "image"][e, t].permute(0, 3, 1, 2).numpy()
            np.testing.assert_array_equal(image, obs.images)
            np.testing.assert_array_equal(td[GROUP, "observation", "features"][e, t].numpy(), obs.features)
            np.testing.assert_array_equal(td["state"][e, t].numpy(), ref.state())
            obs, rewards, done = ref.step_swarm(policy.actions[t, e])
            np.testing.assert_array_equal(td["next", GROUP, "reward"][e, t, :, 0].numpy(), rewards.astype(np.float32))
            assert bool(td["next", "done"][e, t]) == done == ((t + 1) % length == 0)


def test_a_reset_mask_resets_only_the_swarms_it_marks():
    from torchrl.envs.utils import step_mdp

    env = SwarmTorchEnv("wildfire", n_envs=2, episode_steps=30, seed=1)
    td = env.rand_step(env.reset())
    current = step_mdp(td)  # as a collector hands it back, with the swarms to reset marked
    current.set("_reset", torch.tensor([[False], [True]]))
    after = env.reset(current)
    moved = td["next", "state"]
    assert torch.equal(after["state"][0], moved[0])  # swarm 0 flies on
    assert not torch.equal(after["state"][1], moved[1])  # swarm 1 starts its next episode
    with pytest.raises(ValueError, match="n_envs"):
        SwarmTorchEnv("wildfire", n_envs=0)


@pytest.mark.parametrize("task", TASKS)
def test_benchmarl_trains_mappo_and_qmix_on_the_task_for_a_few_hundred_frames(task, tmp_path):
    pytest.importorskip("benchmarl", reason='the benchmarl extra is not installed: pip install -e ".[benchmarl]"')
    from benchmarl.algorithms import MappoConfig, QmixConfig
    from benchmarl.experiment import Experiment, ExperimentConfig
    from benchmarl.models import CnnConfig, MlpConfig

    from experiments.benchmarl_tasks import get_task

    with pytest.raises(ValueError, match="wildfire or flood"):
        get_task("earthquake")
    with pytest.raises(ValueError):
        get_task(task, speed_mps=-1)
    cfg = ExperimentConfig.get_from_yaml()
    settings = {
        "max_n_frames": 240, "on_policy_collected_frames_per_batch": 120, "on_policy_n_envs_per_worker": 2,
        "on_policy_n_minibatch_iters": 1, "on_policy_minibatch_size": 60, "off_policy_collected_frames_per_batch": 120,
        "off_policy_n_envs_per_worker": 2, "off_policy_train_batch_size": 32, "off_policy_memory_size": 480,
        "off_policy_n_optimizer_steps": 1, "off_policy_init_random_frames": 0, "evaluation": False, "loggers": [],
        "create_json": False, "checkpoint_interval": 0, "render": False, "save_folder": str(tmp_path),
    }  # fmt: skip
    for key, value in settings.items():
        setattr(cfg, key, value)
    cnn = CnnConfig(cnn_num_cells=[8, 8, 8], cnn_kernel_sizes=3, cnn_strides=2, cnn_paddings=1,
                    cnn_activation_class=torch.nn.ReLU, mlp_num_cells=[16], mlp_layer_class=torch.nn.Linear,
                    mlp_activation_class=torch.nn.ReLU)  # fmt: skip
    for algorithm in (MappoConfig, QmixConfig):  # on-policy with a centralized critic; off-policy with a mixer
        experiment = Experiment(
            task=get_task(task, n_drones=2, episode_steps=50),
            algorithm_config=algorithm.get_from_yaml(),
            model_config=cnn,
            critic_model_config=MlpConfig.get_from_yaml(),
            seed=0,
            config=cfg,
        )
        before = [p.detach().clone() for p in experiment.policy.parameters()]
        experiment.run()
        assert experiment.total_frames == 240
        after = list(experiment.policy.parameters())
        assert any(not torch.equal(a, b) for a, b in zip(before, after)), f"{algorithm.__name__} did not learn"
        flies_our_validation(experiment.policy, task)


def flies_our_validation(policy, task):
    """The trained policy through the lockstep adapter: BenchMARL's own actions, in float64, whoever flies along."""
    from torchrl.envs import ExplorationType, set_exploration_type

    from experiments.benchmarl_tasks import BenchmarlPolicy
    from experiments.validate import validate_policy

    ours = BenchmarlPolicy(policy, n_drones=2, chunk_swarms=2)
    seen = []

    class Recorder:
        name = "recorder"

        def start(self, seeds, n_drones):
            ours.start(seeds, n_drones)

        def act(self, observation):
            actions = ours.act(observation)
            seen.append(({k: np.array(v) for k, v in observation.items()}, actions))
            return actions

    together = validate_policy(Recorder(), task, [5, 6, 7], 2, {"episode_steps": 50}, progress=False)
    alone = validate_policy(ours, task, [6], 2, {"episode_steps": 50}, progress=False)
    assert together.set_index("seed").loc[6].equals(alone.set_index("seed").loc[6])  # bit for bit
    # most actions were proven from float32 (three convolutions: the certificate runs), the episodes are
    # those of the float64 reference, and so are the actions at every step
    assert ours.certificate is not None and ours.certificate.rows_certified > 0.5 * ours.certificate.rows_seen
    reference = BenchmarlPolicy(policy, n_drones=2, chunk_swarms=2, certified=False)
    assert reference.certificate is None and reference.describe()["actions"] == "float64"
    assert validate_policy(reference, task, [5, 6, 7], 2, {"episode_steps": 50}, progress=False).equals(together)
    for observation, actions in seen:
        np.testing.assert_array_equal(reference.act(observation), actions)
    # the same policy as BenchMARL's own module: unchunked in float64 exactly, in float32 but at near-ties
    f64, f32 = [], []
    with torch.inference_mode(), set_exploration_type(ExplorationType.DETERMINISTIC):
        for observation, actions in seen:
            td = TensorDict(
                {GROUP: {"observation": {
                    "image": torch.from_numpy(observation["image"]).reshape(3, 2, 1, 30, 40).permute(0, 1, 3, 4, 2),
                    "features": torch.from_numpy(observation["features"]).reshape(3, 2, -1)}}},
                batch_size=[3],
            )  # fmt: skip
            f64.append(np.array_equal(ours.net(td.double())[GROUP, "action"].reshape(-1).numpy(), actions))
            f32.append((policy(td.float())[GROUP, "action"].reshape(-1).numpy() == actions).mean())
    assert all(f64) and np.mean(f32) > 0.99


def test_a_benchmarl_sweep_trains_selects_and_validates_runs_that_fly_again_bit_for_bit(tmp_path, capfd):
    """IPPO (its critic a second CNN) and VDN (no global state): the two the training test above leaves out."""
    pytest.importorskip("benchmarl", reason='the benchmarl extra is not installed: pip install -e ".[benchmarl]"')
    import pandas as pd

    from experiments import benchmarl_runs as br
    from experiments import storage
    from experiments.committed import policy_from_record
    from experiments.runs import BenchmarlRun, parse_run
    from experiments.validate import read_episodes, validate_policy

    p = br.protocol(
        "cpu", frames=1600, eval_every=800, eval_episodes=2, ppo_frames_per_batch=800, ppo_minibatch=200,
        ppo_epochs=1, replay_frames_per_batch=800, random_frames=0, memory=2000, anneal_frames=800,
        env_params={"episode_steps": 40},
    )  # fmt: skip
    from experiments.runs import BENCHMARL_ALGORITHMS

    assert tuple(br.ALGORITHMS) == BENCHMARL_ALGORITHMS
    assert br.protocol("cpu").frames == 480_000 and br.protocol("cpu").anneal_frames == 168_000  # the DQN's budget
    with pytest.raises(ValueError, match="multiple of n_envs"):
        br.protocol("cpu", ppo_frames_per_batch=1001)
    seeds = [10000, 10001]
    folders = br.sweep_benchmarl(["ippo", "vdn"], [1], "cpu", tmp_path, p=p, validation_seeds=seeds, progress=False)
    assert "%|" not in capfd.readouterr().err  # no progress bar, BenchMARL's own included
    assert [f.name for f in folders] == [
        "benchmarl-ippo__cpu__seed1_best", "benchmarl-ippo__cpu__seed1_last",
        "benchmarl-vdn__cpu__seed1_best", "benchmarl-vdn__cpu__seed1_last",
    ]  # fmt: skip
    for algorithm in ("ippo", "vdn"):
        run = BenchmarlRun(algorithm, "cpu", 1, "best")
        record = storage.read_record(run.training_dir(tmp_path), required=True)
        assert record["status"] == "finished" and record["total_frames"] == 1600
        evaluations = pd.read_csv(run.training_dir(tmp_path) / "evaluations.csv")
        assert list(evaluations["swarm_steps"]) == [800, 1600]
        assert record["best_evaluation"] == evaluations["mean_metric"].max()
        log = pd.read_csv(run.training_dir(tmp_path) / "training_log.csv")
        assert len(log) == 1600 // 40  # every swarm's episodes of 40 steps, 8 swarms
        # the best snapshot flies the held-out seeds as its evaluation did
        best = br.benchmarl_policy(run, tmp_path)
        again = validate_policy(best, "wildfire", [20000, 20001], 2, {"episode_steps": 40}, progress=False)
        assert again["metric"].mean() == record["best_evaluation"]
        for snapshot in ("best", "last"):
            folder = run.with_snapshot(snapshot).validation_dir(tmp_path)
            assert parse_run(folder.name) == run.with_snapshot(snapshot)
            committed = read_episodes(folder / "episodes.csv")
            flown = validate_policy(
                policy_from_record(storage.read_record(folder), tmp_path), "wildfire", seeds, 2,
                {"episode_steps": 40}, progress=False,
            )  # fmt: skip
            pd.testing.assert_frame_equal(flown, committed, check_exact=True)
    # a sweep beside another one skips the run that the other one holds
    with storage.RunLock(BenchmarlRun("ippo", "cpu", 2).training_dir(tmp_path)):
        assert br.sweep_benchmarl(["ippo"], [2], "cpu", tmp_path, p=p, validation_seeds=seeds, progress=False) == []
    # a second sweep finds everything done
    mtime = (BenchmarlRun("vdn", "cpu", 1, "last").episodes_csv(tmp_path)).stat().st_mtime_ns
    br.sweep_benchmarl(["vdn"], [1], "cpu", tmp_path, p=p, validation_seeds=seeds, progress=False)
    assert BenchmarlRun("vdn", "cpu", 1, "last").episodes_csv(tmp_path).stat().st_mtime_ns == mtime


def test_loading_a_committed_policy_is_quiet_about_the_collector_it_never_runs():
    pytest.importorskip("benchmarl", reason='the benchmarl extra is not installed: pip install -e ".[benchmarl]"')
    import warnings

    from experiments import benchmarl_runs as br

    folder = Path(__file__).resolve().parents[1] / "results" / "training" / "benchmarl_qmix" / "cpu_seed0"
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        policy, record = br.load_policy(folder, "best")
    assert record["algorithm"] == "qmix" and sum(t.numel() for t in policy.parameters()) > 0
    noisy = [str(w.message) for w in seen if "SyncDataCollector" in str(w.message) or "init_random" in str(w.message)]
    assert noisy == []


def test_a_partial_reset_keeps_the_observation_of_the_swarms_that_fly_on():
    from torchrl.envs.utils import step_mdp

    env = SwarmTorchEnv("flood", n_envs=3, episode_steps=30, seed=2)
    td = env.rand_step(env.reset())
    before = step_mdp(td)
    before.set("_reset", torch.tensor([[False], [True], [False]]))
    kept = env._reset(before)  # the environment's own output, before TorchRL merges anything
    image, features = (GROUP, "observation", "image"), (GROUP, "observation", "features")
    for e in (0, 2):
        assert torch.equal(kept[image][e], td["next"][image][e])
        assert torch.equal(kept[features][e], td["next"][features][e])
    assert not torch.equal(kept[features][1], td["next"][features][1])
    # the tensors handed out earlier are never written again
    assert torch.equal(before[features], td["next"][features])


@pytest.mark.parametrize("state", [True, False])
def test_its_fast_step_and_reset_gives_what_torchrls_generic_one_gives(state):
    """Key by key, through the automatic resets of some swarms, with keys a policy adds to the root."""
    from torchrl.envs import EnvBase

    def run(step):
        env = SwarmTorchEnv("wildfire", n_envs=3, n_drones=2, episode_steps=4, seed=5, global_state=state)
        env.swarms[1].world.episode_steps = 3  # swarm 1 resets alone
        td, out = env.reset(), []
        actions = np.random.default_rng(1).integers(0, 2, (11, 3, 2))
        for t in range(11):
            td.set((GROUP, "action"), torch.from_numpy(actions[t]))
            td.set((GROUP, "logits"), torch.full((3, 2, 2), float(t)))  # as a policy writes it
            td.set("collector_mark", torch.full((3, 1), t))
            data, td = step(env, td)
            out.append((data.clone(), td.clone()))
        return out

    fast = run(lambda env, td: env.step_and_maybe_reset(td))
    generic = run(lambda env, td: EnvBase.step_and_maybe_reset(env, td))
    for (d_fast, n_fast), (d_gen, n_gen) in zip(fast, generic):
        for a, b in ((d_fast, d_gen), (n_fast, n_gen)):
            assert set(a.keys(True, True)) == set(b.keys(True, True)) and a.device == b.device
            for key in b.keys(True, True):
                assert torch.equal(a.get(key), b.get(key)), key
