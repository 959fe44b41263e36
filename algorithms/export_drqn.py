"""ONNX export of the DRQN: one decision step with the LSTM state as inputs and outputs.

:func:`algorithms.export.export_onnx` imports this module, which registers the
exporter, the first time it is given a :class:`~algorithms.drqn.DRQN` model
(the DQN exporter cannot handle one: the DRQN's network needs its state)::

    from algorithms.export import OnboardPolicy, export_onnx

    export_onnx(drqn_model, "wildfire_drqn.onnx")
    policy = OnboardPolicy("wildfire_drqn.onnx")
    action = policy.act(image, features, episode_start=True)  # first step of an episode

Graph
-----
Inputs ``image`` (batch, 1, 30, 40) float32, ``features`` (batch, F) float32,
``lstm_h`` and ``lstm_c`` (layers, batch, hidden) float32; outputs
``q_values`` (batch, actions), ``lstm_h_out`` and ``lstm_c_out``. The two
states are declared as :class:`~algorithms.export.RecurrentState` with batch
axis 1, so :class:`~algorithms.export.OnboardPolicy` keeps one state per
batch row (one per drone) and zeroes a row on its ``episode_start``, as
:meth:`DRQN.predict <algorithms.drqn.DRQN.predict>` does.
"""

from __future__ import annotations

import pathlib

import torch as th
from torch import nn

from algorithms.drqn import DRQN, RecurrentQNetwork
from algorithms.export import (
    ONNX_OPSET,
    Q_VALUES,
    RecurrentState,
    example_observation,
    export_module,
    fp32_copy,
    register_exporter,
    training_metadata,
)
from algorithms.policies import FEATURES_KEY, IMAGE_KEY

LSTM_H, LSTM_C = "lstm_h", "lstm_c"


class _RecurrentStepGraph(nn.Module):
    """(image, features, h, c) -> (Q-values, h', c'): one step of a :class:`RecurrentQNetwork`."""

    def __init__(self, q_net: RecurrentQNetwork) -> None:
        super().__init__()
        self.q_net = q_net

    def forward(
        self, image: th.Tensor, features: th.Tensor, h: th.Tensor, c: th.Tensor
    ) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
        sequence = {IMAGE_KEY: image.unsqueeze(1), FEATURES_KEY: features.unsqueeze(1)}
        q, (h_next, c_next) = self.q_net(sequence, (h, c))
        return q[:, 0], h_next, c_next


def recurrent_states(q_net: RecurrentQNetwork) -> tuple[RecurrentState, RecurrentState]:
    """The graph's two state tensors, ``(layers, batch, hidden)`` with batch axis 1."""
    shape = q_net.state_shape
    return (
        RecurrentState(LSTM_H, f"{LSTM_H}_out", shape, batch_axis=1),
        RecurrentState(LSTM_C, f"{LSTM_C}_out", shape, batch_axis=1),
    )


@register_exporter(DRQN)
def export_drqn(
    model: DRQN, path: str | pathlib.Path, *, exporter: str = "auto", opset: int = ONNX_OPSET
) -> pathlib.Path:
    """Write ``model``'s online network as a one-step ONNX graph with LSTM state (module docstring)."""
    q_net = fp32_copy(model.q_net)
    assert isinstance(q_net, RecurrentQNetwork)
    states = recurrent_states(q_net)
    example = example_observation(model.observation_space)
    batch = next(iter(example.values())).shape[0]
    example.update({state.input: state.zeros(batch) for state in states})
    example = {name: th.as_tensor(value) for name, value in example.items()}
    metadata = training_metadata(model, "drqn")
    metadata.update(
        lstm_hidden_size=q_net.lstm_hidden_size,
        n_lstm_layers=q_net.n_lstm_layers,
        trace_length=model.config.trace_length,
    )
    return export_module(
        _RecurrentStepGraph(q_net),
        example,
        path,
        output_names=[Q_VALUES, *(state.output for state in states)],
        recurrent_state=states,
        metadata=metadata,
        exporter=exporter,
        opset=opset,
    )


__all__ = ["LSTM_C", "LSTM_H", "export_drqn", "recurrent_states"]
