"""ONNX export of trained swarm policies, and a runner for onboard computers.

A drone does not need PyTorch or SB3 to fly a trained policy: the network is
written as an ONNX graph (observation in, Q-values out) that onnxruntime
runs on a companion computer. ::

    from algorithms.export import OnboardPolicy, export_onnx

    export_onnx(model, "wildfire_dqn.onnx")      # on the workstation
    policy = OnboardPolicy("wildfire_dqn.onnx")  # onboard: onnxruntime + numpy only
    action = policy.act(image, features)         # image (1, 30, 40) of 0/1, features (1 + 4(N-1),)

Graph convention
----------------
Inputs ``image`` (batch, 1, 30, 40) float32 and ``features`` (batch, F)
float32; output ``q_values`` (batch, actions) float32; the batch axis is
dynamic. A recurrent policy adds one input and one output per state tensor
(e.g. ``lstm_h`` -> ``lstm_h_out``), described by :class:`RecurrentState`;
:class:`OnboardPolicy` then keeps the state between calls and zeroes it on
``episode_start``. The graph's metadata (key ``"algorithms"``, JSON) records
the input/output names, the recurrent state, the spaces and the training
settings, so the runner needs nothing but the file.

Adding an algorithm
-------------------
Write a function ``(model, path, *, exporter, opset) -> Path`` that wraps the
model's network in an ``nn.Module`` whose ``forward`` takes the inputs in the
order above, calls :func:`export_module`, and decorate it with
``@register_exporter(TheAlgorithmClass)``; :func:`export_onnx` then dispatches
to it. :func:`_export_multi_agent_dqn` below is the example. An exporter kept
in its own module (as :mod:`algorithms.export_drqn` for the DRQN) is listed in
:data:`LAZY_EXPORTERS`, and :func:`export_onnx` imports that module the first
time it meets a model of the class, so nobody has to import it by hand.
"""

from __future__ import annotations

import contextlib
import copy
import importlib
import io
import json
import logging
import pathlib
import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import onnx
import onnxruntime as ort
import torch as th
from torch import nn

from algorithms.madqn import MultiAgentDQN
from algorithms.policies import FEATURES_KEY, IMAGE_KEY
from algorithms.serialization import space_to_json

ONNX_OPSET = 18
METADATA_KEY = "algorithms"
Q_VALUES = "q_values"
EXPORTERS: tuple[str, ...] = ("auto", "dynamo", "torchscript")


@dataclass(frozen=True)
class RecurrentState:
    """One recurrent state tensor carried between calls of a graph.

    Attributes
    ----------
    input, output : str
        Names of the graph input that takes the state and of the output that
        returns the next one.
    shape : tuple of int
        The state's shape with the batch axis left out (e.g. ``(1, 100)`` for
        an LSTM's ``h`` of shape (layers, batch, 100)).
    batch_axis : int
        Where the batch axis goes (1 for PyTorch LSTM states).
    """

    input: str
    output: str
    shape: tuple[int, ...]
    batch_axis: int = 0

    def zeros(self, batch_size: int) -> np.ndarray:
        shape = list(self.shape)
        shape.insert(self.batch_axis, batch_size)
        return np.zeros(shape, dtype=np.float32)


def _onnxscript_available() -> bool:
    try:
        import onnxscript  # noqa: F401
    except ImportError:
        return False
    return True


@contextlib.contextmanager
def _quiet_export() -> Any:
    """Silence the exporters' chatter (deprecations, optional-package notices)."""
    logger = logging.getLogger("torch.onnx")
    level = logger.level
    logger.setLevel(logging.ERROR)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            with contextlib.redirect_stdout(io.StringIO()):
                yield
    finally:
        logger.setLevel(level)


def export_module(
    module: nn.Module,
    example_inputs: Mapping[str, th.Tensor],
    path: str | pathlib.Path,
    *,
    output_names: Sequence[str],
    batch_axes: Mapping[str, int] | None = None,
    recurrent_state: Sequence[RecurrentState] = (),
    metadata: Mapping[str, Any] | None = None,
    exporter: str = "auto",
    opset: int = ONNX_OPSET,
) -> pathlib.Path:
    """Write ``module`` as an ONNX graph with a dynamic batch axis.

    Parameters
    ----------
    module : nn.Module
        ``forward`` takes the tensors of ``example_inputs`` positionally, in
        order, and returns one tensor or a tuple matching ``output_names``.
    example_inputs : mapping of str to Tensor
        Graph input names and example values (batch >= 2, so that the batch
        size is not frozen into the graph).
    path : path
        The ``.onnx`` file to write (weights inside the file).
    output_names : sequence of str
    batch_axes : mapping of str to int, optional
        Batch axis per input or output name; 0 where not given (recurrent
        states get theirs from ``recurrent_state``).
    recurrent_state : sequence of RecurrentState
        State inputs/outputs that :class:`OnboardPolicy` carries between calls.
    metadata : mapping, optional
        JSON-compatible data stored under the ``"algorithms"`` metadata key,
        with the input/output names and ``recurrent_state`` added.
    exporter : {"auto", "dynamo", "torchscript"}
        ``"dynamo"`` is PyTorch's ``torch.export``-based exporter (needs the
        ``onnxscript`` package); ``"torchscript"`` is the older tracer;
        ``"auto"`` takes the first that is installed.
    opset : int
        ONNX opset.

    Returns
    -------
    pathlib.Path
    """
    if exporter not in EXPORTERS:
        raise ValueError(f"exporter must be one of {EXPORTERS}, got {exporter!r}")
    if exporter == "auto":
        exporter = "dynamo" if _onnxscript_available() else "torchscript"
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    input_names = list(example_inputs)
    output_names = list(output_names)
    axes = {name: 0 for name in input_names + output_names}
    for state in recurrent_state:
        axes[state.input] = axes[state.output] = state.batch_axis
    axes.update(batch_axes or {})
    args = tuple(example_inputs.values())
    module = module.eval()

    with _quiet_export(), th.no_grad():
        if exporter == "dynamo":
            batch = th.export.Dim("batch")
            program = th.onnx.export(
                module,
                args,
                dynamo=True,
                input_names=input_names,
                output_names=output_names,
                dynamic_shapes=tuple({axes[name]: batch} for name in input_names),
                opset_version=opset,
                verbose=False,
            )
            assert program is not None
            program.save(str(path), external_data=False)
        else:
            th.onnx.export(
                module,
                args,
                str(path),
                dynamo=False,
                input_names=input_names,
                output_names=output_names,
                dynamic_axes={name: {axes[name]: "batch"} for name in input_names + output_names},
                opset_version=opset,
            )

    graph = onnx.load(str(path))
    info = {
        **dict(metadata or {}),
        "inputs": input_names,
        "outputs": output_names,
        "recurrent_state": [asdict(state) for state in recurrent_state],
        "exporter": exporter,
    }
    del graph.metadata_props[:]
    entry = graph.metadata_props.add()
    entry.key, entry.value = METADATA_KEY, json.dumps(info)
    onnx.checker.check_model(graph)
    onnx.save(graph, str(path))
    return path


ExportFunction = Callable[..., pathlib.Path]
_EXPORTERS: dict[type, ExportFunction] = {}

#: ``"module.Class"`` of an algorithm -> the module that registers its exporter, imported by
#: :func:`export_onnx` on first use (``algorithms.export`` itself need not import every algorithm).
LAZY_EXPORTERS: dict[str, str] = {"algorithms.drqn.DRQN": "algorithms.export_drqn"}


def register_exporter(algorithm_class: type) -> Callable[[ExportFunction], ExportFunction]:
    """Decorator: make ``export_onnx`` use the function for ``algorithm_class`` (and subclasses)."""

    def register(function: ExportFunction) -> ExportFunction:
        _EXPORTERS[algorithm_class] = function
        return function

    return register


def export_onnx(
    model: Any, path: str | pathlib.Path, *, exporter: str = "auto", opset: int = ONNX_OPSET
) -> pathlib.Path:
    """Write ``model``'s greedy policy network as an ONNX graph (module docstring).

    Parameters
    ----------
    model : MultiAgentDQN, DRQN or another registered algorithm
    path : path
        The ``.onnx`` file.
    exporter : {"auto", "dynamo", "torchscript"}
        See :func:`export_module`.
    opset : int

    Returns
    -------
    pathlib.Path
    """
    for klass in type(model).__mro__:
        lazy = LAZY_EXPORTERS.get(f"{klass.__module__}.{klass.__qualname__}")
        if lazy is not None and klass not in _EXPORTERS:
            importlib.import_module(lazy)  # registers the exporter
        if klass in _EXPORTERS:
            return _EXPORTERS[klass](model, path, exporter=exporter, opset=opset)
    known = ", ".join(k.__name__ for k in _EXPORTERS)
    raise TypeError(f"no ONNX exporter for {type(model).__name__}; registered: {known}")


def fp32_copy(network: nn.Module) -> nn.Module:
    """A CPU fp32 copy of a network of :mod:`algorithms.policies`, for export.

    Drops the bf16 autocast and channels-last settings (ONNX graphs have no
    memory format; onnxruntime picks its own layouts).
    """
    network = copy.deepcopy(network).cpu().float().eval()
    for module in network.modules():
        if hasattr(module, "precision"):
            module.precision = "fp32"
        if hasattr(module, "channels_last"):
            module.channels_last = False
    return network.to(memory_format=th.contiguous_format)


class _QValueGraph(nn.Module):
    """(image, features) -> Q-values, for a network taking SB3's Dict observation."""

    def __init__(self, q_net: nn.Module) -> None:
        super().__init__()
        self.q_net = q_net

    def forward(self, image: th.Tensor, features: th.Tensor) -> th.Tensor:
        return self.q_net({IMAGE_KEY: image, FEATURES_KEY: features})


def example_observation(observation_space: Any, batch: int = 2) -> dict[str, th.Tensor]:
    """Zero ``image`` and ``features`` example inputs (float32, ``batch`` rows) for :func:`export_module`."""
    return {
        key: th.zeros((batch, *observation_space[key].shape), dtype=th.float32) for key in (IMAGE_KEY, FEATURES_KEY)
    }


def training_metadata(model: Any, kind: str) -> dict[str, Any]:
    """Graph metadata of a :class:`MultiAgentDQN` (or subclass) model: algorithm, net, spaces, training length."""
    return {
        "kind": kind,
        "algorithm": type(model).__name__,
        "net": model.net,
        "n_drones": model.shape.n_drones,
        "observation_space": space_to_json(model.observation_space),
        "action_space": space_to_json(model.action_space),
        "observation_inputs": [IMAGE_KEY, FEATURES_KEY],
        "q_values": Q_VALUES,
        "swarm_steps_trained": model.swarm_steps,
    }


@register_exporter(MultiAgentDQN)
def _export_multi_agent_dqn(
    model: MultiAgentDQN, path: str | pathlib.Path, *, exporter: str, opset: int
) -> pathlib.Path:
    graph = _QValueGraph(fp32_copy(model.q_net))
    return export_module(
        graph,
        example_observation(model.observation_space),
        path,
        output_names=[Q_VALUES],
        metadata=training_metadata(model, "dqn"),
        exporter=exporter,
        opset=opset,
    )


class OnboardPolicy:
    """Runs an exported policy with onnxruntime (no PyTorch needed).

    Parameters
    ----------
    path : path
        A graph written by :func:`export_onnx`.
    num_threads : int
        onnxruntime intra-op threads (1: the drone's other tasks keep the
        other cores; a single decision is too small to split).
    providers : sequence of str, optional
        onnxruntime execution providers (default: CPU).

    Attributes
    ----------
    metadata : dict
        What the exporter recorded (algorithm, net, spaces, ...).

    Notes
    -----
    Observations may be one drone's (``image`` (1, 30, 40), ``features`` (F,))
    or a batch (leading axis); images may be uint8 or bool. For recurrent
    graphs the state of each batch row is kept between calls; the batch size
    must stay the same until :meth:`reset`.
    """

    def __init__(
        self, path: str | pathlib.Path, *, num_threads: int = 1, providers: Sequence[str] | None = None
    ) -> None:
        options = ort.SessionOptions()
        options.intra_op_num_threads = num_threads
        options.inter_op_num_threads = 1
        options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        try:
            self.session = ort.InferenceSession(
                str(path), options, providers=list(providers or ["CPUExecutionProvider"])
            )
        except Exception as err:  # onnxruntime raises its own untyped errors
            raise ValueError(f"cannot open {str(path)!r} as an ONNX policy: {err}") from None
        custom = self.session.get_modelmeta().custom_metadata_map
        if METADATA_KEY not in custom:
            raise ValueError(f"{str(path)!r} was not written by algorithms.export (no {METADATA_KEY!r} metadata)")
        self.metadata: dict[str, Any] = json.loads(custom[METADATA_KEY])
        self.recurrent = [
            RecurrentState(d["input"], d["output"], tuple(d["shape"]), d["batch_axis"])
            for d in self.metadata["recurrent_state"]
        ]
        space = self.metadata.get("observation_space", {}).get("spaces", {})
        self._image_ndim = len(space[IMAGE_KEY]["shape"]) if IMAGE_KEY in space else 3
        self._q_name = self.metadata.get("q_values", self.metadata["outputs"][0])
        self._state: dict[str, np.ndarray] | None = None

    @property
    def is_recurrent(self) -> bool:
        return bool(self.recurrent)

    def reset(self) -> None:
        """Forget the recurrent state (start of new episodes for every row)."""
        self._state = None

    def q_values(self, image: np.ndarray, features: np.ndarray, episode_start: np.ndarray | None = None) -> np.ndarray:
        """Q-values, (actions,) for one observation or (batch, actions) for a batch."""
        image = np.asarray(image)
        single = image.ndim == self._image_ndim
        image = image[None] if single else image
        features = np.asarray(features, dtype=np.float32).reshape(image.shape[0], -1)
        feed = {IMAGE_KEY: image.astype(np.float32, copy=False), FEATURES_KEY: features}
        if self.recurrent:
            feed.update(self._recurrent_feed(image.shape[0], episode_start))
        names = [self._q_name, *(s.output for s in self.recurrent)]
        q, *states = self.session.run(names, feed)
        if self.recurrent:
            self._state = {s.input: value for s, value in zip(self.recurrent, states, strict=True)}
        return q[0] if single else q

    def _recurrent_feed(self, batch: int, episode_start: np.ndarray | None) -> dict[str, np.ndarray]:
        if self._state is None:
            self._state = {s.input: s.zeros(batch) for s in self.recurrent}
        for s in self.recurrent:
            if self._state[s.input].shape[s.batch_axis] != batch:
                raise ValueError(
                    f"batch size changed from {self._state[s.input].shape[s.batch_axis]} to {batch}; call reset() first"
                )
        if episode_start is not None:
            starts = np.flatnonzero(np.asarray(episode_start, dtype=bool).reshape(-1))
            for s in self.recurrent:
                index = [slice(None)] * self._state[s.input].ndim
                index[s.batch_axis] = starts
                self._state[s.input][tuple(index)] = 0.0
        return dict(self._state)

    def act(self, image: np.ndarray, features: np.ndarray, episode_start: np.ndarray | None = None) -> int | np.ndarray:
        """Greedy action: an int for one observation, an int64 array for a batch."""
        q = self.q_values(image, features, episode_start)
        if q.ndim == 1:
            return int(np.argmax(q))
        return np.argmax(q, axis=1)

    def predict(
        self,
        observation: Mapping[str, np.ndarray],
        state: Any = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, None]:
        """SB3-style ``predict`` on a Dict observation (state kept internally)."""
        action = self.act(observation[IMAGE_KEY], observation[FEATURES_KEY], episode_start)
        return np.asarray(action), None


__all__ = [
    "LAZY_EXPORTERS",
    "ONNX_OPSET",
    "Q_VALUES",
    "example_observation",
    "training_metadata",
    "OnboardPolicy",
    "RecurrentState",
    "export_module",
    "export_onnx",
    "fp32_copy",
    "register_exporter",
]
