"""Lockstep adapters: the policies that validation compares, behind one interface.

Validation, the figures and the GIFs fly many episodes together
(:func:`surveillance_env.rollout.rollout`) and ask the policy, once per step,
for the actions of every drone of every episode (the lockstep interface
:class:`~surveillance_env.rollout.LockstepPolicy`: ``start(seeds, n_drones)``,
``act(observation)``; re-exported here). The networks themselves live in
:mod:`algorithms.policies`. Three adapters are offered:

:class:`ModelPolicy`
    A trained :class:`algorithms.MultiAgentDQN` or :class:`algorithms.DRQN`,
    greedy on **float64** Q-values: it runs a float64 copy of the model's
    network on the CPU (the model itself is not touched), because float32
    kernels round differently on different x86-64 CPUs and an argmax at a
    near-tie would then flip and the episode diverge; in float64 the
    differences are ~1e-16 relative and cannot flip an argmax in practice
    (reasoning in :class:`ModelPolicy`); it computes them only for the rows
    whose action float32 arithmetic cannot prove (:mod:`experiments.certify`),
    with the first two convolutions looked up in float64 tables
    (:class:`experiments.certify.Float64Lookup`). A recurrent model keeps one
    LSTM state per drone, in float64 too, and runs every row in float64 with
    the same lookups. :meth:`ModelPolicy.q_values` runs the float64 network
    on batches of exactly ``chunk_rows`` drones (the last batch padded),
    because a CPU convolution or matrix product may round a row differently
    depending on how many rows come with it: with a fixed batch shape every
    drone's Q-values depend on its own observation only, so validating any
    subset of the seeds reproduces the full run bit for bit. With
    ``certified=False`` (the reference the tests compare against) it runs the
    float64 network's own modules throughout.
:class:`RandomPolicy`
    Uniform random actions; each episode draws from its own generator,
    seeded by ``(policy seed, episode seed)``, so it too is independent of
    which episodes run together.
:class:`HeuristicLockstep`
    :class:`surveillance_env.HeuristicPolicy`, the hand-written controller.
"""

from __future__ import annotations

import copy
import json
import zipfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from surveillance_env.rollout import LockstepPolicy, PredictPolicy

#: Drone rows per network call. Measured on 2 CPU cores with the compact net, float32:
#: 36-57 us per row at 32-64 rows, 88 us at 128 and more (cache effects). In float64
#: (what ModelPolicy runs) the cost per row is flat from 32 to 64 rows, about twice float32's.
DEFAULT_CHUNK_ROWS = 50

MODEL_FORMATS = {"algorithms.MultiAgentDQN": "dqn", "algorithms.DRQN": "drqn", "algorithms.QMIX": "qmix"}


class ValidatedPolicy(LockstepPolicy, Protocol):
    """A lockstep policy that validation can record: it also says what it is."""

    def describe(self) -> dict[str, Any]:
        """What identifies the policy, for the validation's ``config.json``."""


def model_kind(path: str | Path) -> str:
    """``"dqn"``, ``"drqn"`` or ``"qmix"``: the algorithm that wrote the model file ``path``."""
    from algorithms.serialization import HEADER_NAME, ModelFileError

    path = Path(path)
    try:
        with zipfile.ZipFile(path) as archive:
            header = json.loads(archive.read(HEADER_NAME))
    except (OSError, KeyError, zipfile.BadZipFile, json.JSONDecodeError) as err:
        raise ModelFileError(f"{str(path)!r} is not a model file of this package ({err})") from None
    fmt = header.get("format")
    if fmt not in MODEL_FORMATS:
        raise ModelFileError(f"{str(path)!r} holds a {fmt!r} model; expected one of {', '.join(MODEL_FORMATS)}")
    return MODEL_FORMATS[fmt]


def load_model(path: str | Path, device: str = "cpu", verify: bool = True) -> Any:
    """Load a trained model with the class that saved it (no code is unpickled).

    With ``verify`` (the default), a model file in a run folder must match the
    digest of the run's record (:func:`experiments.storage.verify_file`).
    """
    if verify:
        from experiments.storage import verify_file

        verify_file(path, required=False)
    kind = model_kind(path)
    if kind == "drqn":
        from algorithms.drqn import DRQN

        model = DRQN.load(path, device=device)
    elif kind == "qmix":  # flies decentralized: every drone greedy on the shared agent network, as a DQN
        from algorithms.qmix import QMIX

        model = QMIX.load(path, device=device)
    else:
        from algorithms.madqn import MultiAgentDQN

        model = MultiAgentDQN.load(path, device=device)
    if verify and not getattr(model, "metadata", None):
        model.metadata = _snapshot_metadata(Path(path))
    return model


def _snapshot_metadata(path: Path) -> dict[str, Any]:
    """What a kept snapshot of a run is, from the run's record, for the snapshots written before they recorded it.

    Only for a file in a run folder's ``snapshots/`` whose digest that
    record holds and matches (the caller has verified it): the record then
    vouches for the file being that run's network at the step its name gives.
    Anything else stays without metadata (:func:`check_model` refuses it).
    """
    from experiments import storage
    from experiments.callbacks import SNAPSHOTS_DIR, snapshot_label, snapshot_name
    from experiments.config import get_config
    from experiments.train import run_metadata

    if path.parent.name != SNAPSHOTS_DIR:
        return {}
    record = storage.read_record(path.parent.parent)
    if f"{SNAPSHOTS_DIR}/{path.name}" not in record.get(storage.DIGESTS_KEY, {}):
        return {}
    try:
        steps = int(path.stem.removeprefix("swarm_steps_"))
        cfg = get_config(record["experiment"], record["preset"]).replace(**record.get("changed_from_preset", {}))
    except (KeyError, ValueError, TypeError):
        return {}
    if snapshot_name(steps) != path.name:
        return {}
    return run_metadata(cfg, int(record["seed"]), snapshot_label(steps), steps)


class ModelMismatchError(ValueError):
    """A model file that is not the model it is used as (another task, experiment, seed ...)."""


def check_model(model: Any, path: str | Path, **expected: Any) -> None:
    """Raise :class:`ModelMismatchError` unless ``model.metadata`` has every value of ``expected`` (None: any).

    Model files record what they are (:func:`experiments.train.run_metadata`):
    task, N, experiment, preset, reward scheme, algorithm, training seed,
    environment parameters, snapshot.
    """
    meta = getattr(model, "metadata", None) or {}
    if not meta:
        raise ModelMismatchError(
            f"{Path(path).as_posix()} does not record its task, experiment or training seed "
            "(written before model files recorded them); train it again"
        )
    wrong = [
        f"its {key} is {meta.get(key)!r}, not {value!r}"
        for key, value in expected.items()
        if value is not None and meta.get(key) != value
    ]
    if wrong:
        raise ModelMismatchError(f"{Path(path).as_posix()} is not the model asked for: " + "; ".join(wrong))


def check_experiment_model(
    model: Any,
    path: str | Path,
    cfg: Any,
    training_seed: int | None = None,
    snapshot: str | None = None,
) -> None:
    """:func:`check_model` against the experiment ``cfg`` (an ``ExperimentConfig``): its task, N,
    name, algorithm and preset, and the training seed and snapshot where given."""
    check_model(
        model,
        path,
        task=cfg.task,
        n_drones=cfg.n_drones,
        experiment=cfg.name,
        algorithm=cfg.algorithm,
        preset=cfg.preset,
        training_seed=training_seed,
        snapshot=snapshot,
    )


class ModelPolicy:
    """A trained model acting greedily on float64 Q-values, in fixed-size batches (module docstring).

    The policy never runs the caller's model: it runs a float64 copy of the
    model's online Q-network on the CPU (:func:`float64_q_network`; the
    caller's model, its weights and its precision setting are left as they
    are, and training is not affected). Every greedy action is the argmax of
    float64 Q-values, for these reasons:

    * The same actions on any x86-64 CPU. float32 kernels differ between
      CPUs (oneDNN and MKL pick other kernels, blockings and summation orders
      on AVX2, AVX-512 and AVX-512-BF16 / AMX machines), so a float32 Q-value
      changes in its last bits (relative ~1e-7) from one CPU to another;
      where the two actions' values are that close the argmax flips, and
      from there on the episode, and so a committed validation CSV, diverges.
      The float64 kernels differ between CPUs just as much, but in float64's
      last bits: relative ~1e-16 per operation, still far below 1e-13 at the
      output of these few layers (sums of a few hundred terms) and the LSTM's
      steps. An argmax can then flip only where the two Q-values agree to
      ~1e-13, which does not happen in practice: over 10 validation episodes
      each of the committed wildfire DQN and DRQN (100,000 greedy decisions
      each) the closest pair of Q-values still differed by 1.5e-9 of their
      size, four orders of magnitude away. The network is evaluated on the
      CPU even when the model was loaded on a GPU (whose kernels differ
      again).
    * Exact inputs and weights. The observations (0/1 images and float32
      features) and the float32 weights are cast to float64 exactly, so the
      float64 network is the trained network, with less rounding.
    * Ties: an exact tie of the two Q-values gives action 0 (the first
      maximum, :func:`numpy.argmax`).

    The float64 Q-values themselves are computed only where they are needed
    (``certified=True``, the default, for the compact feed-forward network):
    :class:`experiments.certify.GapCertificate` evaluates every row in float32
    with a rigorous bound on the error of the gap between the two actions'
    Q-values; where the gap is larger, its sign is exact arithmetic's, so the
    action is float64's, and only the other rows (well under 1 %) go through
    the float64 network, in batches of at most ``chunk_rows`` without padding,
    conv1 and conv2 looked up in float64 (:class:`experiments.certify.Float64Lookup`):
    their Q-values may then differ from the padded batches' in float64's last
    bits, far below any gap an argmax could flip on (see above). A recurrent
    network, which nothing certifies, runs every row in float64 with the same
    lookups and every later layer, its LSTM too, in compiled float64 loops, all
    rows at once, each row's bits its own
    (:class:`experiments.certify.RecurrentFloat64`). The actions, and so every episode, are those of ``certified=False``; tests
    compare them at every step of validation episodes and on constructed
    near-ties.

    A model trained with ``precision="bf16"`` keeps fp32 weights, so it too
    is evaluated in float64, without the bf16 rounding of its hidden
    activations that it acted with during training.

    On torch's modules (the reference, and any image that is not 0/1), rows go
    through the network in batches of exactly ``chunk_rows`` drones
    (the last batch padded with zeros), so that a row's Q-values depend on its
    own observation (and LSTM state) only, not on how many or which rows
    share its batch: validating any subset of the seeds, in any order,
    reproduces the full run bit for bit (tested). A recurrent model keeps one
    LSTM state ``(h, c)`` per drone, in float64 too, zeroed by :meth:`start`.

    Parameters
    ----------
    model : MultiAgentDQN or DRQN
        Not modified; its online network is copied once, here.
    name : str
        Label in results.
    chunk_rows : int
        Drone rows per network call.
    source : str, optional
        Where the model was read from (for the record).
    certified : bool
        Prove most actions from float32 arithmetic and compute the other rows, and a recurrent
        network's, in float64 with conv1 and conv2 looked up (above); False runs every row through
        the float64 network's own modules in padded batches (the reference). Networks
        :func:`experiments.certify.unsupported_image_branch` names always take the reference path.
    """

    #: The arithmetic of the Q-values (recorded in the validation's ``config.json``).
    Q_DTYPE = "float64"

    def __init__(
        self,
        model: Any,
        name: str = "model",
        chunk_rows: int = DEFAULT_CHUNK_ROWS,
        source: str | None = None,
        certified: bool = True,
    ) -> None:
        from experiments.certify import (
            Float64Lookup,
            GapCertificate,
            RecurrentFloat64,
            unsupported,
            unsupported_image_branch,
        )

        if chunk_rows < 1:
            raise ValueError(f"chunk_rows must be >= 1, got {chunk_rows}")
        self.model = model
        self.name = name
        self.chunk_rows = int(chunk_rows)
        self.source = source
        self.net = float64_q_network(model)
        self.recurrent = hasattr(self.net, "state_shape")
        self._state: tuple[np.ndarray, np.ndarray] | None = None
        self.certificate = None
        self.lookup = None  # float64 features with conv1 and conv2 looked up (the rows nothing certifies)
        self.recurrent64 = None  # a recurrent network's step in compiled float64 loops
        if certified and unsupported_image_branch(self.net) is None:
            self.lookup = Float64Lookup(self.net)
            if self.recurrent:
                self.recurrent64 = RecurrentFloat64(self.net, self.lookup)
            elif unsupported(self.net, int(model.action_space.n)) is None:
                self.certificate = GapCertificate(self.net)

    @property
    def n_drones(self) -> int:
        return int(self.model.shape.n_drones)

    def start(self, episode_seeds: Sequence[int | None], n_drones: int) -> None:
        if n_drones != self.n_drones:
            raise ValueError(f"{self.name} was trained for {self.n_drones} drones, not {n_drones}")
        rows = len(episode_seeds) * n_drones
        if self.recurrent:
            layers, hidden = self.net.state_shape
            self._state = (np.zeros((layers, rows, hidden)), np.zeros((layers, rows, hidden)))

    def act(self, observation: dict[str, np.ndarray]) -> np.ndarray:
        """Greedy actions ``(rows,)``: the argmax of :meth:`q_values` (ties: action 0), proven from float32 where it can be."""
        if self.certificate is None:
            return np.argmax(self.q_values(observation), axis=1).astype(np.int64)
        from experiments.certify import MARGIN

        self.model.check_observation(observation)
        images, features = np.asarray(observation["image"]), np.asarray(observation["features"])
        gap, bound = self.certificate(images, features)
        actions = np.where(gap > 0, 0, 1).astype(np.int64)
        doubt = np.flatnonzero(~(np.abs(gap) > MARGIN * bound))
        for lo in range(0, len(doubt), self.chunk_rows):
            rows = doubt[lo : lo + self.chunk_rows]
            actions[rows] = np.argmax(self._feedforward_q(images[rows], features[rows]), axis=1)
        return actions

    def _feedforward_q(self, images: np.ndarray, features: np.ndarray) -> np.ndarray:
        """float64 Q-values of a batch of rows as given (no padding)."""
        import torch as th

        from experiments.certify import binary

        with th.inference_mode():
            if self.lookup is not None and binary(images):
                return self.net.q_net(self.lookup(images, features)).numpy()
            obs = {
                "image": th.from_numpy(images.astype(np.float64)),
                "features": th.from_numpy(features.astype(np.float64)),
            }
            return _feedforward(self.net, obs).numpy()

    def q_values(self, observation: dict[str, np.ndarray]) -> np.ndarray:
        """float64 Q-values ``(rows, actions)`` of one step of every drone; a recurrent model's state advances.

        Rows are drones, as in :meth:`act` (the rows of :meth:`start`).
        """
        import torch as th

        from experiments.certify import binary

        self.model.check_observation(observation)
        images, features = np.asarray(observation["image"]), np.asarray(observation["features"])
        rows = len(images)
        if self.recurrent:
            assert self._state is not None, "start() first"
            if self._state[0].shape[1] != rows:
                raise ValueError(f"start() was for {self._state[0].shape[1]} drone rows, the observation has {rows}")
        if self.recurrent64 is not None and binary(images):
            # compiled float64 loops, conv1 and conv2 looked up: every row's bits its own, all rows at once
            assert self._state is not None
            q, h_new, c_new = self.recurrent64.step(images, features, *self._state)
            self._state = (h_new, c_new)
            return q
        # torch's modules: the padded batches of fixed size keep every row's bits independent of the rows
        # beside it
        c = self.chunk_rows
        q = np.empty((rows, int(self.model.action_space.n)))
        img = np.zeros((c, *images.shape[1:]))
        feat = np.zeros((c, *features.shape[1:]))
        if self.recurrent:
            layers, hidden = self.net.state_shape
            h, cell = np.zeros((layers, c, hidden)), np.zeros((layers, c, hidden))
        with th.inference_mode():
            for lo in range(0, rows, c):
                hi = min(lo + c, rows)
                n = hi - lo
                # float32 features and 0/1 uint8 images are cast to float64 exactly
                img[:n], feat[:n] = images[lo:hi], features[lo:hi]
                img[n:], feat[n:] = 0, 0.0
                obs = {"image": th.from_numpy(img), "features": th.from_numpy(feat)}
                if self.recurrent:
                    assert self._state is not None
                    h[:, :n], cell[:, :n] = self._state[0][:, lo:hi], self._state[1][:, lo:hi]
                    h[:, n:], cell[:, n:] = 0.0, 0.0
                    out, (h_new, c_new) = _recurrent_step(self.net, obs, (th.from_numpy(h), th.from_numpy(cell)))
                    self._state[0][:, lo:hi] = h_new.numpy()[:, :n]
                    self._state[1][:, lo:hi] = c_new.numpy()[:, :n]
                else:
                    out = _feedforward(self.net, obs)
                q[lo:hi] = out.numpy()[:n]
        return q

    def describe(self) -> dict[str, Any]:
        return {
            "kind": "model",
            "algorithm": _algorithm_of(self.model),
            "model": self.source,
            "net": getattr(self.model, "net", None),
            "precision": getattr(self.model, "precision", None),
            # a best snapshot's own step count (its file's counters are those of the end of training)
            "swarm_steps_trained": int(
                (getattr(self.model, "metadata", None) or {}).get("swarm_steps", getattr(self.model, "swarm_steps", 0))
            ),
            "chunk_rows": self.chunk_rows,
            "q_values": f"{self.Q_DTYPE}, cpu",
            # how the float64 actions were obtained (the same actions either way)
            "actions": (
                "float32 with a certified gap, float64 elsewhere"
                if self.certificate
                else "float64, conv1 and conv2 by lookup"
                if self.lookup
                else "float64"
            ),
        }


def _algorithm_of(model: Any) -> str:
    fmt = getattr(type(model), "FILE_FORMAT", "algorithms.MultiAgentDQN")
    return MODEL_FORMATS.get(fmt, "dqn")


def float64_q_network(model: Any) -> Any:
    """A float64 copy, on the CPU, of ``model``'s online Q-network; ``model`` is left untouched.

    The weights are cast from float32 exactly. The copy is in eval mode,
    without gradients, and its convolutions use the channels-last memory
    format whatever the model's precision set up. Run it
    with :func:`_feedforward` / :func:`_recurrent_step`: the network's own
    ``forward`` applies the model's precision (autocast, casts to float32).
    """
    import torch as th

    from algorithms.drqn import RecurrentQNetwork
    from algorithms.policies import ImageFeatureExtractor, SwarmQNetwork

    source = model.policy.q_net
    if not isinstance(source, (SwarmQNetwork, RecurrentQNetwork)):
        raise TypeError(f"ModelPolicy runs SwarmQNetwork and RecurrentQNetwork, not {type(source).__name__}")
    if not isinstance(source.features_extractor, ImageFeatureExtractor):
        raise TypeError(f"ModelPolicy runs the ImageFeatureExtractor, not {type(source.features_extractor).__name__}")
    net = copy.deepcopy(source).to(device="cpu", dtype=th.float64)
    # One memory format whatever the model's precision chose: channels-last, the faster for float64
    # convolutions here (~15% for the compact net on 2 CPU cores, measured).
    net.features_extractor.channels_last = True
    net.features_extractor.image_net.to(memory_format=th.channels_last)
    net.requires_grad_(False)
    return net.eval()


def _feedforward(net: Any, obs: dict[str, Any]) -> Any:
    # SwarmQNetwork.forward without autocast and casts: extractor, hidden layers, output layer (= net.q_net)
    return net.q_net(net.features_extractor(obs))


def _recurrent_step(net: Any, obs: dict[str, Any], state: tuple[Any, Any]) -> tuple[Any, tuple[Any, Any]]:
    # RecurrentQNetwork.step without autocast and casts: extractor, FCs, one LSTM step, output layer
    x = net.pre_lstm(net.features_extractor(obs)).unsqueeze(1)
    out, state = net.lstm(x, state)
    return net.q_out(out[:, 0]), state


class RandomPolicy:
    """Uniformly random actions, one generator per episode seeded by ``(seed, episode seed)``."""

    name = "random"

    def __init__(self, seed: int = 0) -> None:
        self.seed = int(seed)
        self._rngs: list[np.random.Generator] = []
        self._n = 1

    def start(self, episode_seeds: Sequence[int | None], n_drones: int) -> None:
        self._rngs = [np.random.default_rng([self.seed, int(s)]) for s in episode_seeds]
        self._n = n_drones

    def act(self, observation: dict[str, np.ndarray]) -> np.ndarray:
        return np.concatenate([rng.integers(2, size=self._n) for rng in self._rngs])

    def describe(self) -> dict[str, Any]:
        return {"kind": "random", "seed": self.seed}


class HeuristicLockstep(PredictPolicy):
    """The hand-written controller (:class:`surveillance_env.HeuristicPolicy`): steer to fire/flood, circle it.

    ``kwargs`` go to :class:`~surveillance_env.HeuristicPolicy`.
    """

    def __init__(self, **kwargs: Any) -> None:
        from surveillance_env import HeuristicPolicy

        super().__init__(HeuristicPolicy(**kwargs), name="heuristic")
        self.kwargs = kwargs

    def describe(self) -> dict[str, Any]:
        p = self.policy
        return {
            "kind": "heuristic",
            "orbit_radius_m": p.orbit_radius_m,
            "gain": p.gain,
            "search_bank_fraction": p.search_bank_fraction,
        }


__all__ = [
    "DEFAULT_CHUNK_ROWS",
    "HeuristicLockstep",
    "LockstepPolicy",
    "ModelPolicy",
    "RandomPolicy",
    "ValidatedPolicy",
    "check_experiment_model",
    "load_model",
    "model_kind",
]
