"""The policy network (paper §3.1.1) and its one-step evaluation.

Owns: the MLP shape (default 9-6-2: every other sonar plus the key sensors in, the two wheel
commands out), the list of its inputs as computed from a sensor view, and ``Policy``, which runs
the trained weights on one sonar reading with numpy (the runtime path) or torch (the reference).
``Policy.step`` is the per-tick path: it keeps its view, index arrays and buffers from one call
to the next (bench/inference_latency.py measures it). Must never: read files, talk to the
robot, or return a non-finite wheel command.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from itertools import pairwise
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike

from scoutd.learning.dataset import SONAR_COUNT
from scoutd.learning.errors import LearningError, PolicyError
from scoutd.learning.views import EVERY_OTHER_SONAR, make_view

if TYPE_CHECKING:
    import torch

DEFAULT_HIDDEN = (6,)
DEFAULT_ACTIVATION = "tanh"
OUTPUT_NAMES = ("right_wheel_tenth_in_s", "left_wheel_tenth_in_s")

_NUMPY_ACTIVATIONS: dict[str, Callable[[np.ndarray], np.ndarray]] = {
    "tanh": np.tanh,
    "relu": lambda x: np.maximum(x, 0.0),
    "sigmoid": lambda x: 1.0 / (1.0 + np.exp(-x)),
}
ACTIVATIONS = tuple(_NUMPY_ACTIVATIONS)


def build_mlp(layer_sizes: list[int], activation: str = DEFAULT_ACTIVATION) -> torch.nn.Sequential:
    """Fully connected layers with ``activation`` between them and a linear output (torch: the
    training path; imported here so that running a policy never needs torch)."""
    import torch

    torch_activations = {"tanh": torch.nn.Tanh, "relu": torch.nn.ReLU, "sigmoid": torch.nn.Sigmoid}
    if activation not in torch_activations:
        raise LearningError(f"unknown activation {activation!r}: use one of {', '.join(ACTIVATIONS)}")
    if len(layer_sizes) < 2 or any(int(n) < 1 for n in layer_sizes):
        raise LearningError(f"layer sizes must be at least [inputs, outputs], all >= 1, got {layer_sizes}")
    layers: list[torch.nn.Module] = []
    for i, (n_in, n_out) in enumerate(pairwise(layer_sizes)):
        layers.append(torch.nn.Linear(int(n_in), int(n_out), dtype=torch.float64))
        if i < len(layer_sizes) - 2:
            layers.append(torch_activations[activation]())
    return torch.nn.Sequential(*layers)


@dataclass(frozen=True)
class PolicyInputs:
    """Which values feed the network, in order: base sonars, then key sensors of the view."""

    view: str
    key_indices: tuple[int, ...]
    key_names: tuple[str, ...]
    base_sonars: tuple[int, ...] = EVERY_OTHER_SONAR

    @property
    def names(self) -> list[str]:
        return [f"sonar_{i}" for i in self.base_sonars] + [f"key:{n}" for n in self.key_names]

    @property
    def count(self) -> int:
        return len(self.base_sonars) + len(self.key_indices)

    def compute(
        self, sonar_in: np.ndarray, t: np.ndarray | None = None, episode: np.ndarray | None = None
    ) -> np.ndarray:
        """(T, inputs) matrix from (T, 16) sonar ranges in inches."""
        sonar_in = np.asarray(sonar_in, dtype=np.float64)
        view_values = make_view(self.view).compute(sonar_in, t, episode)
        return np.concatenate([sonar_in[:, list(self.base_sonars)], view_values[:, list(self.key_indices)]], axis=1)


class Policy:
    """Trained network plus normalisation, evaluated one step at a time.

    ``step`` keeps the previous reading so that a view with rates sees the same differences
    it saw in training.
    """

    def __init__(
        self,
        weights: list[tuple[np.ndarray, np.ndarray]],
        activation: str,
        inputs: PolicyInputs,
        input_mean,
        input_std,
        output_mean,
        output_std,
    ):
        if activation not in _NUMPY_ACTIVATIONS:
            raise LearningError(f"unknown activation {activation!r}: use one of {', '.join(ACTIVATIONS)}")
        self.weights = [(np.asarray(w, np.float64), np.asarray(b, np.float64)) for w, b in weights]
        self.activation = activation
        self.inputs = inputs
        self.input_mean = np.asarray(input_mean, np.float64)
        self.input_std = np.asarray(input_std, np.float64)
        self.output_mean = np.asarray(output_mean, np.float64)
        self.output_std = np.asarray(output_std, np.float64)
        if self.weights[0][0].shape[1] != inputs.count or self.input_mean.shape != (inputs.count,):
            raise LearningError(
                f"network takes {self.weights[0][0].shape[1]} inputs but the input list has {inputs.count}"
            )
        self._act = _NUMPY_ACTIVATIONS[activation]
        # Per-tick state of ``step``: built once here because a tick costs as much in making the
        # view, index lists and arrays as in the network itself. Row 0 holds the previous
        # reading, row 1 the current one; ``_has_previous`` says whether row 0 is valid.
        self._view = make_view(inputs.view)
        self._base = np.array(inputs.base_sonars, dtype=np.intp)
        self._keys = np.array(inputs.key_indices, dtype=np.intp)
        self._readings = np.zeros((2, SONAR_COUNT))
        self._times = np.zeros(2)
        self._inputs_row = np.zeros((1, inputs.count))
        self._has_previous = False

    @staticmethod
    def from_bundle(bundle: dict) -> Policy:
        norm = bundle["normalisation"]
        inputs = PolicyInputs(
            view=bundle["input_view"],
            key_indices=tuple(bundle["key_sensor_indices"]),
            key_names=tuple(bundle["key_sensor_names"]),
            base_sonars=tuple(bundle["base_sonars"]),
        )
        weights = [(layer["weight"], layer["bias"]) for layer in bundle["weights"]]
        return Policy(
            weights,
            bundle["activation"],
            inputs,
            norm["input_mean"],
            norm["input_std"],
            norm["output_mean"],
            norm["output_std"],
        )

    def forward_numpy(self, inputs: np.ndarray) -> np.ndarray:
        """Wheel commands (right, left) in 0.1 in/s for rows of network inputs."""
        return self._forward(np.atleast_2d(inputs))

    def _forward(self, rows: np.ndarray) -> np.ndarray:
        # The one numpy evaluation: ``step`` goes through it too, so both give identical bits.
        # An overflow is not warned about: its inf or NaN is the one clear error of ``_checked``.
        with np.errstate(over="ignore", invalid="ignore"):
            x = (rows - self.input_mean) / self.input_std
            for i, (w, b) in enumerate(self.weights):
                x = x @ w.T + b
                if i < len(self.weights) - 1:
                    x = self._act(x)
            commands = x * self.output_std + self.output_mean
        return self._checked(commands)

    def forward_torch(self, inputs: np.ndarray) -> np.ndarray:
        """Same as ``forward_numpy`` through a torch module (the training code path; needs torch)."""
        import torch

        sizes = [self.weights[0][0].shape[1]] + [w.shape[0] for w, _ in self.weights]
        net = build_mlp(sizes, self.activation)
        linear = [m for m in net if isinstance(m, torch.nn.Linear)]
        with torch.no_grad():
            for module, (w, b) in zip(linear, self.weights, strict=True):
                module.weight.copy_(torch.from_numpy(w))
                module.bias.copy_(torch.from_numpy(b))
            x = torch.from_numpy(np.atleast_2d(inputs).astype(np.float64)) - torch.from_numpy(self.input_mean)
            y = net(x / torch.from_numpy(self.input_std)).numpy()
        return self._checked(y * self.output_std + self.output_mean)

    def step(self, sonar_in_row: ArrayLike, t: float | None = None) -> np.ndarray:
        """Wheel commands (right, left) in 0.1 in/s for one 16-sonar reading in inches.

        Raises:
            PolicyError: a non-finite reading or output (the caller must stop the robot).
        """
        row = np.asarray(sonar_in_row, dtype=np.float64)
        if row.size != SONAR_COUNT:
            raise LearningError(f"a sonar reading has {SONAR_COUNT} ranges in inches, got shape {row.shape}")
        if not np.isfinite(row).all():
            raise PolicyError("sonar reading contains NaN or infinity; stop the robot and check the sensor link")
        readings, times = self._readings, self._times
        if self._has_previous:
            now = float(t) if t is not None else times[1] + 1.0
            readings[0] = readings[1]
            times[0] = times[1]
            first = 0
        else:
            now = float(t) if t is not None else 0.0
            first = 1
        readings[1] = row.reshape(-1)
        times[1] = now
        self._has_previous = True
        # The view sees exactly the one or two rows it saw in training at this step.
        values = self._view.compute(readings[first:], times[first:])
        x = self._inputs_row
        x[0, : self._base.size] = readings[1, self._base]
        x[0, self._base.size :] = values[-1, self._keys]
        return self._forward(x)[0]

    def reset(self) -> None:
        """Forget the previous reading (a new episode starts)."""
        self._has_previous = False

    @staticmethod
    def _checked(commands: np.ndarray) -> np.ndarray:
        if not np.isfinite(commands).all():
            raise PolicyError("policy produced a non-finite wheel command; stop the robot and retrain or reload")
        return commands
