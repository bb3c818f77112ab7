"""Policy bundles: one file with everything needed to run and watch a trained policy.

Owns: the bundle's content (weights, layer sizes, activation, inputs and their order, the sonar
ring assumption, units, normalisation, key sensors, characteristic vector, monitor calibration,
training-data hash, software version), its file format and atomic save, and a strict load that
names the file and what is wrong.

The file is safetensors: the weights, the normalisation, the input range and the characteristic
vector as float64 tensors, everything else as one JSON document in the header's metadata. It
loads with ``safetensors.numpy``, so the robot runs a model with numpy alone; torch is needed only
to train (``train_bundle`` takes a trained torch network) and to read the bundles of version 0.1
(torch.save files), which ``load_bundle`` still accepts when torch is installed and marks with
``file_format = "torch-legacy"`` so a front end can suggest ``scoutctl model convert``.
In memory a bundle is a plain dict whose arrays are numpy arrays.

Must never: unpickle anything (the legacy path uses ``weights_only=True``), import torch unless
a torch file is read or a torch network is saved, or leave a half-written bundle in place.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from scoutd.durable import atomic_write
from scoutd.learning.dataset import SONAR_COUNT
from scoutd.learning.errors import BundleError, LearningError
from scoutd.learning.model import OUTPUT_NAMES, Policy
from scoutd.learning.views import make_view
from scoutd.version import software_version

if TYPE_CHECKING:  # training types: importing them at run time would pull in torch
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
#: The safetensors header key holding the JSON half of the bundle.
METADATA_KEY = "superscout.bundle"
#: What ``load_bundle`` puts in ``bundle["file_format"]``.
SAFETENSORS = "safetensors"
TORCH_LEGACY = "torch-legacy"
#: File-name suffix of new bundles (the loader reads the content, not the name).
BUNDLE_SUFFIX = ".safetensors"

__all__ = [
    "BundleError",
    "save_bundle",
    "write_bundle",
    "load_bundle",
    "software_version",
    "policy_from_bundle",
    "bundle_summary",
    "check_bundle_against_robot",
]


def _array(values) -> np.ndarray:
    return np.ascontiguousarray(np.asarray(values, dtype=np.float64))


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


def _build(
    train_result: TrainResult, selection: SelectionResult, monitor_calibration: dict | None, network_index: int | None
) -> dict:
    index = train_result.best_index if network_index is None else network_index
    net = train_result.networks[index]
    # A torch.nn.Linear is the only module with both a 2-D weight and a bias; checking for the
    # attributes keeps torch out of this module's imports.
    parameters = [(getattr(m, "weight", None), getattr(m, "bias", None)) for m in net]
    linear = [(w, b) for w, b in parameters if w is not None and b is not None]
    norm = train_result.normalisation
    inputs = train_result.inputs
    return {
        "format": BUNDLE_FORMAT,
        "format_version": BUNDLE_VERSION,
        "software_version": software_version(),
        "layer_sizes": list(train_result.layer_sizes),
        "activation": train_result.activation,
        "weights": [
            {"weight": _array(w.detach().cpu().numpy()), "bias": _array(b.detach().cpu().numpy())} for w, b in linear
        ],
        "input_names": inputs.names,
        "input_view": inputs.view,
        "base_sonars": list(inputs.base_sonars),
        "key_sensor_indices": list(inputs.key_indices),
        "key_sensor_names": list(inputs.key_names),
        "output_names": list(OUTPUT_NAMES),
        "sonar_count": SONAR_COUNT,
        "sonar_order": SONAR_ORDER,
        "units": dict(UNITS),
        "normalisation": {k: _array(v) for k, v in norm.items()},
        "input_low": _array(train_result.input_low),
        "input_high": _array(train_result.input_high),
        "characteristic_vector": _array(selection.characteristic_vector),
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


# -- the file format -----------------------------------------------------------------------------

#: Top-level fields stored as tensors (the rest of the bundle is JSON metadata).
_TENSOR_FIELDS = ("input_low", "input_high", "characteristic_vector")


def _split(bundle: dict) -> tuple[dict[str, np.ndarray], dict]:
    """(tensors by name, the JSON-able rest) of an in-memory bundle."""
    tensors: dict[str, np.ndarray] = {}
    for i, layer in enumerate(bundle.get("weights", [])):
        tensors[f"layers.{i}.weight"] = _array(layer["weight"])
        tensors[f"layers.{i}.bias"] = _array(layer["bias"])
    for key, value in (bundle.get("normalisation") or {}).items():
        tensors[f"normalisation.{key}"] = _array(value)
    for key in _TENSOR_FIELDS:
        if key in bundle:
            tensors[key] = _array(bundle[key])
    rest = {k: v for k, v in bundle.items() if k not in ("weights", "normalisation", "file_format", *_TENSOR_FIELDS)}
    rest["layer_count"] = len(bundle.get("weights", []))
    rest["normalisation_keys"] = sorted((bundle.get("normalisation") or {}).keys())
    return tensors, _plain(rest)


def _join(tensors: dict[str, np.ndarray], rest: dict, where: str) -> dict:
    bundle = dict(rest)
    try:
        layers = int(bundle.pop("layer_count"))
        norm_keys = list(bundle.pop("normalisation_keys"))
        bundle["weights"] = [
            {"weight": tensors[f"layers.{i}.weight"], "bias": tensors[f"layers.{i}.bias"]} for i in range(layers)
        ]
        bundle["normalisation"] = {k: tensors[f"normalisation.{k}"] for k in norm_keys}
        for key in _TENSOR_FIELDS:
            bundle[key] = tensors[key]
    except (KeyError, TypeError, ValueError) as exc:
        raise BundleError(f"{where}: bundle lacks tensor {exc}; it is incomplete, retrain") from exc
    return bundle


def bundle_bytes(bundle: dict) -> bytes:
    """The safetensors file of an in-memory bundle."""
    from safetensors.numpy import save

    tensors, rest = _split(bundle)
    return save(tensors, metadata={METADATA_KEY: json.dumps(rest, sort_keys=True)})


def write_bundle(path: str | os.PathLike, bundle: dict) -> Path:
    """Write an in-memory bundle atomically (``scoutctl model convert``, and tests that need a
    bundle with one field changed). It is written as given: ``load_bundle`` is the check."""
    data = bundle_bytes(bundle)
    return atomic_write(Path(path), lambda stream: stream.write(data))


def save_bundle(
    path: str | os.PathLike,
    train_result: TrainResult,
    selection: SelectionResult,
    monitor_calibration: dict | None = None,
    *,
    network_index: int | None = None,
) -> Path:
    """Write the bundle of a training run atomically: temp file in the same folder, fsync,
    rename, folder fsync."""
    return write_bundle(path, _build(train_result, selection, monitor_calibration, network_index))


# -- loading -------------------------------------------------------------------------------------

_REQUIRED = (
    "layer_sizes",
    "activation",
    "weights",
    "input_names",
    "input_view",
    "base_sonars",
    "key_sensor_indices",
    "key_sensor_names",
    "sonar_count",
    "normalisation",
    "characteristic_vector",
    "monitor",
    "training",
)
_ZIP_MAGIC = b"PK\x03\x04"  # torch.save's container since torch 1.6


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
        if (
            not (isinstance(w, np.ndarray) and isinstance(b, np.ndarray))
            or w.shape != (sizes[i + 1], sizes[i])
            or b.shape != (sizes[i + 1],)
        ):
            raise BundleError(f"{where}: layer {i} weights do not match layer sizes {sizes}")
        if not (np.isfinite(w).all() and np.isfinite(b).all()):
            raise BundleError(f"{where}: layer {i} holds non-finite weights; retrain")
    if (
        len(bundle["input_names"]) != sizes[0]
        or len(bundle["base_sonars"]) + len(bundle["key_sensor_indices"]) != sizes[0]
    ):
        raise BundleError(f"{where}: input list does not match the network's {sizes[0]} inputs")
    norm = bundle["normalisation"]
    for key, n in (
        ("input_mean", sizes[0]),
        ("input_std", sizes[0]),
        ("output_mean", sizes[-1]),
        ("output_std", sizes[-1]),
    ):
        value = norm.get(key) if isinstance(norm, dict) else None
        if not isinstance(value, np.ndarray) or value.shape != (n,):
            raise BundleError(f"{where}: normalisation {key} is missing or of the wrong size")
    if len(bundle["characteristic_vector"]) != len(bundle["key_sensor_indices"]):
        raise BundleError(f"{where}: characteristic vector and key sensors differ in length")
    if len(bundle["key_sensor_names"]) != len(bundle["key_sensor_indices"]):
        raise BundleError(f"{where}: key sensor names and indices differ in length; retrain")
    _validate_inputs(bundle, where)


def _validate_inputs(bundle: dict, where: str) -> None:
    """What the network reads must exist on this robot, and its scaling must divide: a bundle
    that passes here never fails on its first reading (a sonar 99, a zero spread)."""
    base = bundle["base_sonars"]
    if not all(_is_index(i, SONAR_COUNT) for i in base):
        raise BundleError(f"{where}: base sonars {base} name sonars outside 0-{SONAR_COUNT - 1}; retrain")
    try:
        view = make_view(bundle["input_view"])
    except LearningError as exc:
        raise BundleError(f"{where}: {exc}; retrain with this software") from None
    keys = bundle["key_sensor_indices"]
    if not all(_is_index(i, len(view.sensor_names)) for i in keys):
        raise BundleError(
            f"{where}: key sensor indices {keys} are outside the {view.name!r} view's "
            f"{len(view.sensor_names)} sensors; retrain"
        )
    norm = bundle["normalisation"]
    for key in ("input_mean", "input_std", "output_mean", "output_std"):
        value = norm[key]
        if not np.isfinite(value).all() or (key.endswith("_std") and not (value > 0).all()):
            kind = "finite and above 0" if key.endswith("_std") else "finite"
            raise BundleError(f"{where}: normalisation {key} must be {kind}; the bundle is corrupt, retrain")


def _is_index(value, count: int) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and 0 <= value < count


def _numpy_tree(value):
    """The legacy bundle's torch tensors as numpy arrays (float64), everything else as is."""
    if isinstance(value, dict):
        return {k: _numpy_tree(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_numpy_tree(v) for v in value]
    if hasattr(value, "detach") and hasattr(value, "numpy"):
        return _array(value.detach().cpu().numpy())
    return value


def _load_torch_legacy(path: str | os.PathLike, where: str) -> dict:
    try:
        import torch
    except ImportError as exc:
        raise BundleError(
            f"{where}: an old torch-format bundle, and torch is not installed here; convert it "
            "where torch is (`scoutctl model convert`) or install 'superscout[train]'"
        ) from exc
    try:
        bundle = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch's own words ("Please file an issue") would mislead: say ours
        raise BundleError(f"{where}: {_why_unreadable(Path(path))}") from exc
    return _numpy_tree(bundle)


def _load_safetensors(data: bytes, where: str) -> dict:
    from safetensors import SafetensorError
    from safetensors.numpy import load

    if not data:
        raise BundleError(
            f"{where}: the file is empty, not a model bundle; train a new one with `scoutctl train`, or check the path"
        )

    retrain = "train a new one with `scoutctl train`, or check the path"
    header_len = int.from_bytes(data[:8], "little") if len(data) >= 8 else 0
    try:
        tensors = load(data)
        # The header is JSON after an 8-byte little-endian length: safetensors.numpy.load gives
        # the tensors only, so the metadata is read from the header here.
        header = json.loads(data[8 : 8 + header_len])
    except (SafetensorError, ValueError, UnicodeDecodeError, RecursionError) as exc:
        if BUNDLE_FORMAT.encode() in data[8 : 8 + min(header_len, 1 << 20)]:
            raise BundleError(
                f"{where}: the model bundle is torn (the file ends before its last part: an "
                f"interrupted copy?); copy it again or {retrain}"
            ) from exc
        raise BundleError(f"{where}: not a model bundle (not a file `scoutctl train` writes); {retrain}") from exc
    text = (header.get("__metadata__") or {}).get(METADATA_KEY)
    if text is None:
        raise BundleError(
            f"{where}: a safetensors file but not a superscout policy bundle; train one with `scoutctl train`"
        )
    try:
        rest = json.loads(text)
    except (ValueError, RecursionError) as exc:
        raise BundleError(f"{where}: the bundle's metadata is not valid JSON; the file is corrupt, retrain") from exc
    if not isinstance(rest, dict) or rest.get("format") != BUNDLE_FORMAT:
        raise BundleError(f"{where}: not a superscout policy bundle; train one with `scoutctl train`")
    return _join(tensors, rest, where)


def load_bundle(path: str | os.PathLike) -> dict:
    """Read and check a bundle: safetensors, or (with torch installed) an old torch.save file.

    ``bundle["file_format"]`` says which it was (``SAFETENSORS`` or ``TORCH_LEGACY``).

    Raises:
        BundleError: missing, torn, corrupt, of another format, or internally inconsistent.
    """
    where = str(path)
    try:
        data = Path(path).read_bytes()
    except FileNotFoundError as exc:
        raise BundleError(f"{where}: no such bundle; train one first or check the path") from exc
    except IsADirectoryError as exc:
        raise BundleError(f"{where}: is a folder, not a model bundle; name the bundle file") from exc
    except OSError as exc:
        raise BundleError(
            f"{where}: cannot read the bundle ({exc.strerror}); check the path and its permissions"
        ) from exc
    if data.startswith(_ZIP_MAGIC):
        bundle, file_format = _load_torch_legacy(path, where), TORCH_LEGACY
    else:
        bundle, file_format = _load_safetensors(data, where), SAFETENSORS
    try:
        _validate(bundle, where)
    except (TypeError, AttributeError, KeyError, ValueError) as exc:
        if isinstance(exc, BundleError):
            raise
        # hand-edited metadata: a field of the wrong kind (a number where a list goes)
        raise BundleError(f"{where}: the bundle's fields are of the wrong kind ({exc}); retrain") from None
    bundle["file_format"] = file_format
    return bundle


#: torch.save writes a zip archive; every zip begins with a local file header.
_ZIP_MAGIC = b"PK\x03\x04"


def _why_unreadable(path: Path) -> str:
    """Why torch could not load the old-format bundle ``path``, in words that say what to do."""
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
        return (
            f"the model bundle is torn (the file ends before its last part: an interrupted copy?); "
            f"copy it again or {retrain}"
        )
    return (
        f"a PyTorch file, but not a superscout model bundle (it holds objects other than plain "
        f"weights and settings); {retrain}"
    )


def check_bundle_against_robot(bundle: dict, path: str) -> None:
    """Refuse a bundle trained for another sonar ring or other units (clear BundleError).

    Learning-layer knowledge of what a bundle assumes; both ``scoutctl run`` and a model
    installed over the fleet ask it before a bundle may drive this robot."""
    if int(bundle.get("sonar_count", -1)) != SONAR_COUNT:
        raise BundleError(
            f"{path}: trained for {bundle.get('sonar_count')} sonars, this robot has {SONAR_COUNT}; "
            "train a model on this robot's demonstrations"
        )
    if bundle.get("sonar_order") != SONAR_ORDER:
        raise BundleError(
            f"{path}: trained with sonar numbering {bundle.get('sonar_order')!r}, this runtime uses "
            f"{SONAR_ORDER!r}; retrain on recordings from this robot"
        )
    if not str(bundle.get("units", {}).get("sonar", "")).startswith("inches"):
        raise BundleError(
            f"{path}: trained on sonar in {bundle.get('units', {}).get('sonar')!r}, the robot reports inches; retrain"
        )


def policy_from_bundle(bundle: dict) -> Policy:
    return Policy.from_bundle(bundle)


def bundle_summary(bundle: dict) -> dict:
    """What ``scoutctl model show`` prints: the bundle without its weights, as JSON-able data."""
    return {
        "file_format": bundle.get("file_format"),
        "format_version": bundle["format_version"],
        "software_version": bundle.get("software_version"),
        "layer_sizes": list(bundle["layer_sizes"]),
        "activation": bundle["activation"],
        "inputs": list(bundle["input_names"]),
        "input_view": bundle["input_view"],
        "outputs": list(bundle.get("output_names", OUTPUT_NAMES)),
        "key_sensors": [
            {"index": int(i), "name": n}
            for i, n in zip(bundle["key_sensor_indices"], bundle["key_sensor_names"], strict=True)
        ],
        "characteristic_vector": _plain(bundle["characteristic_vector"]),
        "sonar_count": bundle["sonar_count"],
        "sonar_order": bundle.get("sonar_order"),
        "units": bundle.get("units"),
        "monitor": _plain(bundle["monitor"]),
        "selection": _plain(bundle.get("selection")),
        "training": {k: v for k, v in _plain(bundle["training"]).items() if k != "per_seed"},
    }
