"""Policy bundles: one file with everything needed to run and watch a trained policy.

Owns: the bundle's content (weights, layer sizes, activation, inputs and their order, the sonar
ring assumption, units, normalisation, key sensors, characteristic vector, monitor calibration,
training-data hash, software version), its atomic save, and a strict load with
``weights_only=True`` that names the file and what is wrong. Must never: pickle objects other
than plain tensors, dicts, lists, strings and numbers, or leave a half-written bundle in place.
"""

from __future__ import annotations

import os
from importlib import metadata
from pathlib import Path

import numpy as np
import torch

from scoutd.durable import atomic_write

from scoutd.learning.dataset import SONAR_COUNT
from scoutd.learning.errors import BundleError
from scoutd.learning.model import OUTPUT_NAMES, Policy
from scoutd.learning.selection import SelectionResult
from scoutd.learning.train import TrainResult

BUNDLE_FORMAT = "superscout-policy-bundle"
BUNDLE_VERSION = 1
SONAR_ORDER = "sonar 0 straight ahead, numbers increasing counter-clockwise, 22.5 degrees apart"
UNITS = {
    "sonar": "inches, 255 = no echo",
    "inputs": "inches (raw sonar and pair differences), inches per second (rates)",
    "outputs": "wheel speed, 0.1 in/s, (right, left)",
    "distance": "view units (inches for raw and pairs)",
    "slope": "distance units per second",
}

__all__ = ["BundleError", "save_bundle", "load_bundle", "software_version", "policy_from_bundle"]


def software_version() -> str:
    try:
        return metadata.version("superscout")
    except metadata.PackageNotFoundError:
        return "0+unknown"


def _tensor(values) -> torch.Tensor:
    return torch.tensor(np.asarray(values, dtype=np.float64))


def _plain(value):
    """JSON-like copy with numpy scalars and arrays turned into floats and lists."""
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    return value


def _build(train_result: TrainResult, selection: SelectionResult, monitor_calibration: dict | None,
           network_index: int | None) -> dict:
    index = train_result.best_index if network_index is None else network_index
    net = train_result.networks[index]
    linear = [m for m in net if isinstance(m, torch.nn.Linear)]
    norm = train_result.normalisation
    inputs = train_result.inputs
    return {
        "format": BUNDLE_FORMAT,
        "format_version": BUNDLE_VERSION,
        "software_version": software_version(),
        "layer_sizes": list(train_result.layer_sizes),
        "activation": train_result.activation,
        "weights": [{"weight": m.weight.detach().clone(), "bias": m.bias.detach().clone()} for m in linear],
        "input_names": inputs.names,
        "input_view": inputs.view,
        "base_sonars": list(inputs.base_sonars),
        "key_sensor_indices": list(inputs.key_indices),
        "key_sensor_names": list(inputs.key_names),
        "output_names": list(OUTPUT_NAMES),
        "sonar_count": SONAR_COUNT,
        "sonar_order": SONAR_ORDER,
        "units": dict(UNITS),
        "normalisation": {k: _tensor(v) for k, v in norm.items()},
        "input_low": _tensor(train_result.input_low),
        "input_high": _tensor(train_result.input_high),
        "characteristic_vector": _tensor(selection.characteristic_vector),
        "selection": {
            "view": selection.view,
            "params": _plain(selection.params),
            "tolerance": float(selection.tolerance),
            "key_cut": float(selection.key_cut),
            "kept_fraction": selection.kept_fraction,
        },
        "monitor": _plain(monitor_calibration or {}),
        "training": {
            "data_sha256": train_result.data_sha256,
            "selection": train_result.selection,
            "seed": int(train_result.per_seed[index]["seed"]),
            "per_seed": _plain(train_result.per_seed),
            "split": train_result.split,
            "settings": _plain(train_result.settings),
        },
    }


def save_bundle(path: str | os.PathLike, train_result: TrainResult, selection: SelectionResult,
                monitor_calibration: dict | None = None, *, network_index: int | None = None) -> Path:
    """Write the bundle atomically: temp file in the same folder, fsync, rename, folder fsync."""
    target = Path(path)
    bundle = _build(train_result, selection, monitor_calibration, network_index)
    atomic_write(target, lambda stream: torch.save(bundle, stream))
    return target


_REQUIRED = ("layer_sizes", "activation", "weights", "input_names", "input_view", "base_sonars",
             "key_sensor_indices", "key_sensor_names", "sonar_count", "normalisation",
             "characteristic_vector", "monitor", "training")


def _validate(bundle, where: str) -> None:
    if not isinstance(bundle, dict) or bundle.get("format") != BUNDLE_FORMAT:
        raise BundleError(f"{where}: not a superscout policy bundle; train one with `scoutctl train`")
    if bundle.get("format_version") != BUNDLE_VERSION:
        raise BundleError(
            f"{where}: bundle format v{bundle.get('format_version')} but this software reads "
            f"v{BUNDLE_VERSION}; retrain or use the matching software version"
        )
    missing = [k for k in _REQUIRED if k not in bundle]
    if missing:
        raise BundleError(f"{where}: bundle lacks {', '.join(missing)}; it is incomplete, retrain")
    if bundle["sonar_count"] != SONAR_COUNT:
        raise BundleError(f"{where}: bundle expects {bundle['sonar_count']} sonars, this robot has {SONAR_COUNT}")
    sizes = bundle["layer_sizes"]
    layers = bundle["weights"]
    if len(layers) != len(sizes) - 1:
        raise BundleError(f"{where}: {len(layers)} weight layers for layer sizes {sizes}")
    for i, layer in enumerate(layers):
        w, b = layer.get("weight"), layer.get("bias")
        if not (isinstance(w, torch.Tensor) and isinstance(b, torch.Tensor)) or \
                tuple(w.shape) != (sizes[i + 1], sizes[i]) or tuple(b.shape) != (sizes[i + 1],):
            raise BundleError(f"{where}: layer {i} weights do not match layer sizes {sizes}")
        if not (torch.isfinite(w).all() and torch.isfinite(b).all()):
            raise BundleError(f"{where}: layer {i} holds non-finite weights; retrain")
    if len(bundle["input_names"]) != sizes[0] or \
            len(bundle["base_sonars"]) + len(bundle["key_sensor_indices"]) != sizes[0]:
        raise BundleError(f"{where}: input list does not match the network's {sizes[0]} inputs")
    norm = bundle["normalisation"]
    for key, n in (("input_mean", sizes[0]), ("input_std", sizes[0]),
                   ("output_mean", sizes[-1]), ("output_std", sizes[-1])):
        value = norm.get(key) if isinstance(norm, dict) else None
        if not isinstance(value, torch.Tensor) or tuple(value.shape) != (n,):
            raise BundleError(f"{where}: normalisation {key} is missing or of the wrong size")
    if len(bundle["characteristic_vector"]) != len(bundle["key_sensor_indices"]):
        raise BundleError(f"{where}: characteristic vector and key sensors differ in length")


def load_bundle(path: str | os.PathLike) -> dict:
    """Read and check a bundle (``weights_only=True``: plain data only).

    Raises:
        BundleError: missing, torn, corrupt, of another format, or internally inconsistent.
    """
    where = str(path)
    try:
        bundle = torch.load(path, map_location="cpu", weights_only=True)
    except FileNotFoundError as exc:
        raise BundleError(f"{where}: no such bundle; train one first or check the path") from exc
    except IsADirectoryError as exc:
        raise BundleError(f"{where}: is a folder, not a model bundle; give the bundle's file") from exc
    except Exception as exc:  # torch's own words ("Please file an issue") would mislead: say ours
        raise BundleError(f"{where}: {_why_unreadable(Path(path))}") from exc
    _validate(bundle, where)
    return bundle


#: torch.save writes a zip archive; every zip begins with a local file header.
_ZIP_MAGIC = b"PK\x03\x04"


def _why_unreadable(path: Path) -> str:
    """Why torch could not load ``path``, in words that say what to do."""
    import zipfile

    retrain = "train a new one with `scoutctl train`, or check the path"
    try:
        with open(path, "rb") as stream:
            head = stream.read(len(_ZIP_MAGIC))
    except OSError as exc:
        return f"cannot read the file ({exc.strerror or exc}); check the path and its permissions"
    if not head:
        return f"the file is empty, not a model bundle; {retrain}"
    if head != _ZIP_MAGIC:
        return f"not a model bundle (not a file `scoutctl train` writes); {retrain}"
    if not zipfile.is_zipfile(path):
        return (f"the model bundle is torn (the file ends before its last part: an interrupted copy?); "
                f"copy it again or {retrain}")
    return (f"a PyTorch file, but not a superscout model bundle (it holds objects other than plain "
            f"weights and settings); {retrain}")


def policy_from_bundle(bundle: dict) -> Policy:
    return Policy.from_bundle(bundle)
