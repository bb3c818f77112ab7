"""Training the policy network from a demonstration and its selection (paper §3.1).

Owns: which steps train (the filter's mask, all steps, or the ground-truth labels), the
validation split by episode, normalisation, one deterministic training run per seed with Adam
on minibatches, the optional per-step loss weights that keep the base demonstrations' share of the
loss (``base_share``), the pick of the best seed by validation loss, and an optional one-line progress
bar on stderr. Must never: read or write files, touch the robot, or change torch's global
settings beyond the call (seed, threads and determinism are restored afterwards).
"""

from __future__ import annotations

import sys
from collections.abc import Mapping
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from firmware_proto.units import S16_MAX, SONAR_MAX_IN
from scoutd.learning.dataset import DemoArrays
from scoutd.learning.errors import LearningError
from scoutd.learning.known_inputs import KnownInputsRule, known_inputs
from scoutd.learning.model import DEFAULT_ACTIVATION, DEFAULT_HIDDEN, OUTPUT_NAMES, PolicyInputs, build_mlp
from scoutd.learning.selection import SelectionResult, demo_sha256, select

SELECTIONS = ("auto", "none", "truth")
DEFAULT_SEEDS = (0, 1, 2, 3, 4)
#: Inputs whose spread in the training set is below this keep std 1, so a sonar that read 255
#: throughout passes through as a constant instead of dividing by zero.
MIN_STD = 1e-6


@dataclass
class TrainResult:
    """One trained network per seed and everything needed to judge and bundle them."""

    networks: list[torch.nn.Sequential]
    per_seed: list[dict]
    best_index: int
    layer_sizes: list[int]
    activation: str
    inputs: PolicyInputs
    normalisation: dict[str, np.ndarray]
    selection: str
    train_mask: np.ndarray
    val_mask: np.ndarray
    split: str
    data_sha256: str
    input_low: np.ndarray
    input_high: np.ndarray
    settings: dict = field(default_factory=dict)

    @property
    def best(self) -> torch.nn.Sequential:
        return self.networks[self.best_index]

    def summary(self) -> dict:
        """Plain-data summary for ``--json``."""
        return {
            "selection": self.selection,
            "layer_sizes": self.layer_sizes,
            "activation": self.activation,
            "inputs": self.inputs.names,
            "outputs": list(OUTPUT_NAMES),
            "train_steps": int(self.train_mask.sum()),
            "val_steps": int(self.val_mask.sum()),
            "split": self.split,
            "seeds": self.per_seed,
            "best_seed": self.per_seed[self.best_index]["seed"],
            "data_sha256": self.data_sha256,
            **self.settings,
        }


def training_mask(demo: DemoArrays, result: SelectionResult, selection: str) -> np.ndarray:
    """Steps that may train under ``selection`` ("auto", "none" or "truth")."""
    if selection == "auto":
        return result.keep.copy()
    if selection == "none":
        return np.ones(demo.steps, dtype=bool)
    if selection == "truth":
        if demo.label is None:
            raise LearningError(
                f"{demo.source or 'demonstration'}: selection 'truth' needs ground-truth labels, "
                "which this demonstration lacks; use selection 'auto'"
            )
        return ~np.asarray(demo.label, dtype=bool)
    raise LearningError(f"unknown selection {selection!r}: use one of {', '.join(SELECTIONS)}")


def split_by_episode(demo: DemoArrays, val_fraction: float, parts: tuple[int, ...] = ()) -> tuple[np.ndarray, str]:
    """Validation mask holding out whole episodes (the last ones), or a tail block of one.

    The last ``ceil(val_fraction x episodes)`` episodes are held out, keeping at least one for
    training. With a single episode its last ``val_fraction`` of steps is held out as one
    contiguous block, so neighbouring (nearly identical) steps do not leak into validation.

    ``parts``: step indices where the data splits into parts that are each held out on their own
    (e.g. the base demonstrations and the interventions appended to them), so the validation
    loss, and with it the seed kept, covers every part and not only the last one.
    """
    if not 0.0 <= val_fraction < 1.0:
        raise LearningError(f"validation fraction must be in [0, 1), got {val_fraction}")
    slices = demo.episode_slices()
    val = np.zeros(demo.steps, dtype=bool)
    if val_fraction == 0.0:
        return val, "nothing held out"
    if not parts:
        _hold_out(slices, val, val_fraction)
        return val, _described(slices, val)
    cuts = [0, *sorted(int(c) for c in parts), demo.steps]
    if len(set(cuts)) != len(cuts) or cuts[1] <= 0 or cuts[-2] >= demo.steps:
        raise LearningError(f"validation parts must start inside the {demo.steps} steps, got {list(parts)}")
    hows = []
    for first, stop in zip(cuts[:-1], cuts[1:], strict=True):
        inside = [(eid, part) for eid, part in slices if first <= part.start < stop]
        if any(part.stop > stop for _, part in inside):
            raise LearningError(f"validation part at step {stop} splits an episode; start parts at episode starts")
        part_val = np.zeros(demo.steps, dtype=bool)
        _hold_out(inside, part_val, val_fraction)
        val |= part_val
        hows.append(f"steps {first}-{stop - 1}: " + _described(inside, part_val))
    return val, "; ".join(hows)


def _hold_out(slices: list[tuple[int, slice]], val: np.ndarray, val_fraction: float) -> None:
    """Mark in ``val`` the held-out part of these episodes (see ``split_by_episode``)."""
    if len(slices) == 1:
        part = slices[0][1]
        cut = part.start + int(round((part.stop - part.start) * (1.0 - val_fraction)))
        val[cut : part.stop] = True
        return
    held = min(len(slices) - 1, max(1, int(np.ceil(val_fraction * len(slices)))))
    for _, part in slices[-held:]:
        val[part] = True


def _described(slices: list[tuple[int, slice]], val: np.ndarray) -> str:
    if len(slices) == 1:
        return f"single episode: last {int(val[slices[0][1]].sum())} steps held out"
    held = [eid for eid, part in slices if val[part.start]]
    return f"episodes {held} held out of {len(slices)}"


def base_share_weights(base: np.ndarray, share: float) -> np.ndarray | None:
    """Per-step loss weights (mean 1) under which the ``base`` steps weigh ``share`` of the loss
    as a group, or None (plain mean) when they already weigh that much or more by their count,
    or when either group is empty.

    ``base``: bool per step, True for a step of the base demonstrations (the files given), False
    for an appended one. Each base step weighs share / p, each appended one (1 - share) / (1 - p),
    p the base steps' fraction: the groups' totals are then share and 1 - share of the whole.
    """
    if not 0.0 < share < 1.0:
        raise LearningError(f"the base demonstrations' share of the loss must be in (0, 1), got {share}")
    base = np.asarray(base, dtype=bool)
    p = float(base.mean()) if base.size else 0.0
    if p >= share or p == 0.0 or p == 1.0:
        return None
    return np.where(base, share / p, (1.0 - share) / (1.0 - p))


class _Progress:
    """One updating line on stderr; silent when not a terminal or when disabled."""

    def __init__(self, enabled: bool | None):
        stream = sys.stderr
        self.enabled = stream.isatty() if enabled is None else enabled
        self.stream = stream
        self.width = 0

    def show(self, text: str) -> None:
        if self.enabled:
            self.stream.write("\r" + text.ljust(self.width))
            self.stream.flush()
            self.width = len(text)

    def close(self) -> None:
        if self.enabled and self.width:
            self.stream.write("\n")
            self.stream.flush()


@contextmanager
def _deterministic(seed: int, threads: int):
    previous_threads = torch.get_num_threads()
    previous_det = torch.are_deterministic_algorithms_enabled()
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        torch.set_num_threads(threads)
        torch.use_deterministic_algorithms(True)
        try:
            yield
        finally:
            torch.use_deterministic_algorithms(previous_det)
            torch.set_num_threads(previous_threads)


def _weighted_mse(w: torch.Tensor | None):
    """The loss: torch's plain MSE without weights; with them, each step's squared error (mean
    over the two wheels) times its weight, averaged over the steps."""
    if w is None:
        plain = torch.nn.MSELoss()
        return lambda out, y, rows=None: plain(out, y)

    def loss(out: torch.Tensor, y: torch.Tensor, rows: torch.Tensor | None = None) -> torch.Tensor:
        weights = w if rows is None else w[rows]
        return (((out - y) ** 2).mean(dim=1) * weights).mean()

    return loss


def _fit_one(
    x_train,
    y_train,
    x_val,
    y_val,
    layer_sizes,
    activation,
    seed,
    epochs,
    lr,
    batch_size,
    threads,
    progress,
    label,
    w_train=None,
    w_val=None,
    start_weights=None,
):
    with _deterministic(seed, threads):
        net = build_mlp(layer_sizes, activation)
        if start_weights is not None:
            linear = [m for m in net if isinstance(m, torch.nn.Linear)]
            with torch.no_grad():
                for module, (weight, bias) in zip(linear, start_weights, strict=True):
                    module.weight.copy_(torch.from_numpy(np.asarray(weight, dtype=np.float64)))
                    module.bias.copy_(torch.from_numpy(np.asarray(bias, dtype=np.float64)))
        optimiser = torch.optim.Adam(net.parameters(), lr=lr)
        generator = torch.Generator().manual_seed(seed)
        loss_fn, val_loss_fn = _weighted_mse(w_train), _weighted_mse(w_val)
        n = x_train.shape[0]
        history = []
        for epoch in range(epochs):
            order = torch.randperm(n, generator=generator)
            net.train()
            for begin in range(0, n, batch_size):
                batch = order[begin : begin + batch_size]
                optimiser.zero_grad()
                loss = loss_fn(net(x_train[batch]), y_train[batch], batch)
                loss.backward()
                optimiser.step()
            with torch.no_grad():
                train_loss = float(loss_fn(net(x_train), y_train))
                val_loss = float(val_loss_fn(net(x_val), y_val)) if x_val.shape[0] else float("nan")
            history.append((train_loss, val_loss))
            progress.show(f"{label} epoch {epoch + 1}/{epochs} loss {train_loss:.4f} val {val_loss:.4f}")
        if not np.isfinite(train_loss):
            raise LearningError(f"training diverged for seed {seed} (loss {train_loss}); lower the learning rate")
    return net, history


def check_start(bundle: Mapping[str, Any], inputs: PolicyInputs, layer_sizes: list[int], activation: str) -> None:
    """A network to start from takes this training's inputs through the same layers.

    Raises:
        LearningError: its inputs, layer sizes or activation differ, saying which.
    """
    theirs = [str(n) for n in bundle.get("input_names", ())]
    if theirs != inputs.names:
        raise LearningError(
            f"the network to start from takes the inputs {', '.join(theirs)}; this training's are "
            f"{', '.join(inputs.names)}: train with its view and key sensors, or start afresh"
        )
    if [int(n) for n in bundle.get("layer_sizes", ())] != list(layer_sizes) or bundle.get("activation") != activation:
        raise LearningError(
            f"the network to start from has layers {bundle.get('layer_sizes')} ({bundle.get('activation')}); this "
            f"training's are {layer_sizes} ({activation}): give the same hidden layers, or start afresh"
        )


def rescale_weights(
    weights: list[Mapping[str, Any]], scaling: Mapping[str, Any], new_scaling: Mapping[str, Any]
) -> list[tuple[np.ndarray, np.ndarray]]:
    """A network's layers re-expressed for other input and command scaling, computing the same
    commands from the same readings (to rounding).

    The inputs enter as (x - mean) / std; the first layer absorbs the change of mean and std, the
    last layer the change of the commands' mean and std. The layers between are unchanged.
    ``weights``: the bundle's layers ({"weight", "bias"}); the scalings: ``input_mean``,
    ``input_std``, ``output_mean``, ``output_std``.
    """
    layers = [
        (np.array(layer["weight"], dtype=np.float64), np.array(layer["bias"], dtype=np.float64)) for layer in weights
    ]

    def unpacked(given: Mapping[str, Any]) -> tuple[np.ndarray, ...]:
        return tuple(
            np.asarray(given[k], dtype=np.float64) for k in ("input_mean", "input_std", "output_mean", "output_std")
        )

    x_mean, x_std, y_mean, y_std = unpacked(scaling)
    new_x_mean, new_x_std, new_y_mean, new_y_std = unpacked(new_scaling)
    weight, bias = layers[0]
    # W (x - m) / s + b with x = s' z + m'  =  (W s'/s) z + W (m' - m) / s + b
    layers[0] = (weight * (new_x_std / x_std), bias + weight @ ((new_x_mean - x_mean) / x_std))
    weight, bias = layers[-1]
    # commands y = out * t + u; the new outputs are (y - u') / t'
    layers[-1] = (weight * (y_std / new_y_std)[:, None], (bias * y_std + y_mean - new_y_mean) / new_y_std)
    return layers


def _scaling(values: np.ndarray, names, what: str, source: str | None) -> tuple[np.ndarray, np.ndarray]:
    """Each column's mean and std over the training steps (a std below ``MIN_STD`` is 1), or a
    LearningError naming the first column whose scaling is not a finite number above 0: values
    no robot reports (a sonar of 1e300 in) would write a bundle that cannot drive."""
    with np.errstate(over="ignore", invalid="ignore"):
        mean, std = values.mean(axis=0), values.std(axis=0)
    std = np.where(std < MIN_STD, 1.0, std)
    for i, name in enumerate(names):
        if not (np.isfinite(mean[i]) and np.isfinite(std[i]) and std[i] > 0):
            column = values[:, i]
            finite = column[np.isfinite(column)]
            largest = f"{np.abs(finite).max():.3g}" if finite.size else "none"
            raise LearningError(
                f"{source or 'demonstration'}: cannot scale {what} {name} for training (its mean or spread "
                f"over the training steps is not a finite number; {column.size - finite.size} non-finite "
                f"value(s), largest finite magnitude {largest}); a sonar reports 0-{SONAR_MAX_IN} in and a wheel "
                f"command is within +-{S16_MAX} 0.1 in/s: repair the data or leave the file out"
            )
    return mean, std


def _rmse(net: torch.nn.Module, x: torch.Tensor, y: torch.Tensor, y_std: np.ndarray) -> float:
    """Root-mean-square wheel-command error in 0.1 in/s."""
    error = (net(x) - y).numpy() * y_std
    return float(np.sqrt(np.mean(error**2)))


def train(
    demos: DemoArrays,
    selection_result: SelectionResult | None = None,
    *,
    selection: str = "auto",
    seeds=DEFAULT_SEEDS,
    epochs: int = 100,
    hidden=DEFAULT_HIDDEN,
    activation: str = DEFAULT_ACTIVATION,
    lr: float = 0.01,
    batch_size: int = 256,
    val_fraction: float = 0.2,
    val_parts: tuple[int, ...] = (),
    base_steps: int | None = None,
    base_share: float | None = None,
    known_inputs_rule: KnownInputsRule | None = None,
    start_from: Mapping[str, Any] | None = None,
    threads: int = 1,
    progress: bool | None = None,
) -> TrainResult:
    """Train one network per seed; the best by validation loss is ``result.best``.

    ``selection_result`` supplies the key sensors (network inputs) whatever ``selection`` is;
    without one the filter runs with its defaults.

    ``base_share`` with ``base_steps``: the first ``base_steps`` steps (the base demonstrations;
    the rest were appended) weigh at least ``base_share`` of the training loss as a group, and of
    the validation loss that keeps the seed (``base_share_weights``, on each set's own counts).
    None: every step weighs the same, the plain mean.

    ``known_inputs_rule`` with ``base_steps``: each appended step whose inputs lie among the base's
    usable steps (``known_inputs``) is dropped, or trains with its base neighbours' mean command,
    as the rule says; in training and validation alike. The count is in ``settings``.

    ``start_from`` (a loaded bundle): every seed's network starts from its weights, re-expressed
    for this training set's own input and command scaling (``rescale_weights``), so training
    begins from the network it holds driving exactly as it did; the seeds then differ only in the
    order of the batches. Its inputs, layers and activation must be this training's
    (``check_start``).

    Raises:
        LearningError: unknown selection, missing labels for "truth", a selection result from
            other data, too few training steps, or a diverging run.
    """
    if selection not in SELECTIONS:
        raise LearningError(f"unknown selection {selection!r}: use one of {', '.join(SELECTIONS)}")
    seeds = [int(s) for s in seeds]
    if not seeds:
        raise LearningError("give at least one seed")
    if epochs < 1 or batch_size < 1:
        raise LearningError("epochs and batch size must be >= 1")
    is_base: np.ndarray | None = None  # per step: one of the base demonstrations
    if base_share is not None or known_inputs_rule is not None:
        if base_steps is None or not 0 < base_steps < demos.steps:
            what = "a share of the loss for" if base_share is not None else "judging appended steps against"
            raise LearningError(
                f"{what} the base demonstrations needs them followed by appended steps: "
                f"base steps {base_steps} of {demos.steps}"
            )
        is_base = np.arange(demos.steps) < base_steps
    sha = demo_sha256(demos)
    result = selection_result if selection_result is not None else select(demos)
    if result.data_sha256 != sha:
        raise LearningError(
            "the selection result was computed on other data (sha256 differs): re-run the "
            "selection on this demonstration"
        )
    if not np.all(np.isfinite(demos.cmd)):
        raise LearningError(f"{demos.source or 'demonstration'}: wheel commands contain NaN; repair the data")
    inputs = PolicyInputs(view=result.view, key_indices=tuple(result.key_indices), key_names=tuple(result.key_names))
    x_all = inputs.compute(demos.sonar_in, demos.t, demos.episode)
    y_all = np.array(demos.cmd, dtype=np.float64)  # a copy: base-command may rewrite appended rows
    usable = training_mask(demos, result, selection)
    known_summary: dict | None = None
    if known_inputs_rule is not None and is_base is not None:
        base_rows, appended_rows = np.flatnonzero(usable & is_base), np.flatnonzero(usable & ~is_base)
        if base_rows.size and appended_rows.size:
            found = known_inputs(x_all[base_rows], y_all[base_rows], x_all[appended_rows], known_inputs_rule)
            at_known = appended_rows[found.known]
            if known_inputs_rule.at_known == "drop":
                usable[at_known] = False
            else:
                y_all[at_known] = found.base_command[found.known]
            known_summary = found.summary()
    held_out, split = split_by_episode(demos, val_fraction, val_parts)
    train_mask, val_mask = usable & ~held_out, usable & held_out
    if train_mask.sum() < 2:
        raise LearningError(
            f"only {int(train_mask.sum())} training steps after selection '{selection}' and the "
            "validation split: record more or lower the validation fraction"
        )
    layer_sizes = [inputs.count, *[int(h) for h in hidden], len(OUTPUT_NAMES)]
    x_mean, x_std = _scaling(x_all[train_mask], inputs.names, "input", demos.source)
    y_mean, y_std = _scaling(y_all[train_mask], OUTPUT_NAMES, "wheel command", demos.source)
    own_scaling = {"input_mean": x_mean, "input_std": x_std, "output_mean": y_mean, "output_std": y_std}
    start_weights = None
    if start_from is not None:
        check_start(start_from, inputs, layer_sizes, activation)
        start_weights = rescale_weights(start_from["weights"], start_from["normalisation"], own_scaling)

    def tensors(mask: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
        return (torch.from_numpy((x_all[mask] - x_mean) / x_std), torch.from_numpy((y_all[mask] - y_mean) / y_std))

    x_train, y_train = tensors(train_mask)
    x_val, y_val = tensors(val_mask)
    w_train: torch.Tensor | None = None
    w_val: torch.Tensor | None = None
    if base_share is not None and is_base is not None:
        w_train, w_val = (
            None if (w := base_share_weights(is_base[mask], base_share)) is None else torch.from_numpy(w)
            for mask in (train_mask, val_mask)
        )
    clean: tuple[torch.Tensor, torch.Tensor] | None = None
    if demos.label is not None:
        clean = tensors(held_out & ~np.asarray(demos.label, dtype=bool))
    bar = _Progress(progress)
    networks, per_seed = [], []
    try:
        for n, seed in enumerate(seeds):
            net, history = _fit_one(
                x_train,
                y_train,
                x_val,
                y_val,
                layer_sizes,
                activation,
                seed,
                epochs,
                lr,
                batch_size,
                threads,
                bar,
                f"seed {seed} ({n + 1}/{len(seeds)})",
                w_train,
                w_val,
                start_weights,
            )
            networks.append(net)
            entry = {"seed": seed, "train_loss": history[-1][0], "val_loss": history[-1][1]}
            with torch.no_grad():
                if x_val.shape[0]:
                    entry["val_rmse_tenth_in_s"] = _rmse(net, x_val, y_val, y_std)
                if clean is not None and clean[0].shape[0]:
                    # Physical units, so runs with different selections compare directly.
                    entry["clean_val_rmse_tenth_in_s"] = _rmse(net, *clean, y_std)
            per_seed.append(entry)
    finally:
        bar.close()
    scores = [e["val_loss"] if np.isfinite(e["val_loss"]) else e["train_loss"] for e in per_seed]
    return TrainResult(
        networks=networks,
        per_seed=per_seed,
        best_index=int(np.argmin(scores)),
        layer_sizes=layer_sizes,
        activation=activation,
        inputs=inputs,
        normalisation=own_scaling,
        selection=selection,
        train_mask=train_mask,
        val_mask=val_mask,
        split=split,
        data_sha256=sha,
        input_low=x_all[train_mask].min(axis=0),
        input_high=x_all[train_mask].max(axis=0),
        settings={
            "epochs": epochs,
            "lr": lr,
            "batch_size": batch_size,
            "val_fraction": val_fraction,
            "optimiser": "adam",
            "loss": "mse on normalised wheel commands",
            **(
                {
                    "base_share": base_share,
                    "base_train_steps": int((train_mask & is_base).sum()),
                    "loss_weighted": w_train is not None,
                }
                if base_share is not None and is_base is not None
                else {}
            ),
            **({"known_inputs": known_summary} if known_summary is not None else {}),
            **(
                {
                    "started_from": {
                        "data_sha256": start_from.get("training", {}).get("data_sha256"),
                        "seed": start_from.get("training", {}).get("seed"),
                    }
                }
                if start_from is not None
                else {}
            ),
        },
    )
