"""``scoutctl model show|convert``: look inside a policy bundle, and turn an old torch bundle
into the safetensors format.

Owns: those two verbs' parser, their printing and their errors. Must never: write over the file
it reads, or write anything but a bundle that ``load_bundle`` accepts.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from scoutd.learning.bundle import BUNDLE_SUFFIX, TORCH_LEGACY, bundle_summary, load_bundle, write_bundle
from scoutd.learning.errors import BundleError
from scoutd.outputs import check_output_parent

CONVERT_HINT = "an old torch-format bundle; `scoutctl model convert {path}` writes it as safetensors"


def add_parser(sub, example) -> None:
    p = sub.add_parser(
        "model",
        help="look inside a policy bundle, or convert an old one",
        description="Show what a trained policy bundle holds, or convert a torch-format bundle "
        "(superscout 0.1) to the safetensors format.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=example("scoutctl model show wall.safetensors\nscoutctl model convert old-wall.pt"),
    )
    msub = p.add_subparsers(dest="model_verb", metavar="ACTION", required=True)
    q = msub.add_parser(
        "show",
        help="inputs, layer sizes, key sensors, characteristic vector, monitor calibration, "
        "training data hash and versions of a bundle",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=example("scoutctl model show wall.safetensors --json"),
    )
    q.add_argument("model", help="the bundle file")
    q.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    q.set_defaults(func=cmd_model_show)
    q = msub.add_parser(
        "convert",
        help="rewrite an old torch-format bundle as safetensors (needs torch)",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=example("scoutctl model convert old-wall.pt\nscoutctl model convert old-wall.pt --out wall.safetensors"),
    )
    q.add_argument("model", help="the old bundle (torch.save format)")
    q.add_argument(
        "--out",
        default=None,
        help=f"the new bundle (default: the same name with {BUNDLE_SUFFIX}); never the input itself",
    )
    q.set_defaults(func=cmd_model_convert)


def _fmt_numbers(values) -> str:
    return ", ".join(f"{float(v):.3g}" for v in values)


def cmd_model_show(args: argparse.Namespace) -> int:
    summary = bundle_summary(load_bundle(args.model))
    if args.json:
        print(json.dumps(summary, indent=2, sort_keys=True))
        return 0
    training = summary["training"]
    monitor = summary["monitor"] or {}
    keys = ", ".join(f"{k['name']} (#{k['index']})" for k in summary["key_sensors"])
    print(
        f"{args.model}: superscout policy bundle v{summary['format_version']} ({summary['file_format']}), "
        f"made by superscout {summary['software_version']}"
    )
    print(f"  network        {'-'.join(str(n) for n in summary['layer_sizes'])}, {summary['activation']} hidden units")
    print(f"  inputs         {', '.join(summary['inputs'])} (view {summary['input_view']})")
    print(f"  outputs        {', '.join(summary['outputs'])}")
    print(f"  key sensors    {keys}")
    print(f"  characteristic {_fmt_numbers(summary['characteristic_vector'])}")
    calibration = ", ".join(
        f"{k} {v:.4g}" if isinstance(v, float) else f"{k} {v}"
        for k, v in sorted(monitor.items())
        if not isinstance(v, (list, dict))
    )
    print(f"  monitor        {calibration or 'not calibrated'}")
    if monitor:
        print(f"  monitor rules  {monitor_rules(monitor)}")
    print(
        f"  trained on     data sha256 {training.get('data_sha256')}, selection {training.get('selection')}, "
        f"seed {training.get('seed')}"
    )
    print(f"  sonar ring     {summary['sonar_count']} sonars, {summary['sonar_order']}")
    if summary["file_format"] == TORCH_LEGACY:
        print(f"  note           {CONVERT_HINT.format(path=args.model)}")
    return 0


def cmd_model_convert(args: argparse.Namespace) -> int:
    source = Path(args.model)
    target = Path(args.out) if args.out else source.with_suffix(BUNDLE_SUFFIX)
    if target.exists() and target.resolve() == source.resolve():
        raise BundleError(f"{target}: is the bundle being converted; name another file with --out")
    bundle = load_bundle(source)
    if bundle["file_format"] != TORCH_LEGACY:
        raise BundleError(f"{source}: already a safetensors bundle; nothing to convert")
    if target.exists():
        raise BundleError(f"{target}: exists; remove it or name another file with --out")
    check_output_parent(target, "--out")
    write_bundle(target, bundle)
    load_bundle(target)  # the new file must read back before we say it is done
    print(f"{source} -> {target}: converted to safetensors")
    return 0


def monitor_rules(monitor: dict) -> str:
    """The rules a bundle's monitor runs, named as its alerts name them."""
    rules = ["degrading (trend)"]
    if monitor.get("input_low") is not None:
        rules.append("out_of_range (range guard)")
    envelope = monitor.get("envelope")
    if envelope:
        rules.append(
            f"envelope (every input, margin {envelope.get('margin', float('nan')):g}, "
            f"{envelope['dwell']} steps outside)"
        )
    return ", ".join(rules)
