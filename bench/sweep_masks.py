"""What in the filter's mask moves a sweep row's filtered networks away from the hand-filtered
ones (docs/learning.md §8, "Why midline share-40 missed").

Takes one experiment folder (a sweep row's ``rows/ROW`` or a whole experiment: report.json,
demos/ with their ``.selection.json`` sidecars), and for each demonstration set trains networks
on masks built from the hand filter (the ground-truth labels) and the filter's kept steps,
adding or removing one kind of difference at a time, and drives each network as the experiment
does (``scoutd.jobs.experiment.drive_network``). The kinds (training episodes only, the
validation episode trains nothing):

* ``kept_ends``: labelled repositioning steps the filter kept within ``--edge-s`` of the
  repositioning's end (the drive-out's last second);
* ``kept_whole``: labelled repositionings the filter kept entirely;
* ``kept_other``: the other labelled steps the filter kept;
* ``dropped_after``: unlabelled steps the filter dropped within ``--after-s`` after a
  repositioning's end (the start of the correction);
* ``dropped_other``: the other unlabelled steps the filter dropped.

Writes the mean vector difference per mask, set and seed to bench/results/sweep_masks.json.
Usage: ``PYTHONPATH=. python bench/sweep_masks.py /tmp/onset/sw/mid/rows/share-40 --seeds 4``
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from bench._common import write_result

KINDS = ("kept_ends", "kept_whole", "kept_other", "dropped_after", "dropped_other")

#: Each mask: a base ("hand" = not labelled, "filter" = the filter's kept steps) and the kinds
#: switched to the other side (for "hand": added as the filter has them; for "filter": undone).
MASKS = {
    "hand": ("hand", ()),
    "hand-dropped_after": ("hand", ("dropped_after",)),
    "hand-dropped_other": ("hand", ("dropped_other",)),
    "hand+kept_ends": ("hand", ("kept_ends",)),
    "hand+kept_whole": ("hand", ("kept_whole",)),
    "hand+kept_other": ("hand", ("kept_other",)),
    "hand+all_kept": ("hand", ("kept_ends", "kept_whole", "kept_other")),
    "filter": ("filter", ()),
    "filter+dropped_after": ("filter", ("dropped_after",)),
    "filter-kept": ("filter", ("kept_ends", "kept_whole", "kept_other")),
}


def _runs(label: np.ndarray, episode: np.ndarray) -> list[tuple[int, int]]:
    """[start, stop) of each labelled stretch, split at episode boundaries."""
    edges = np.flatnonzero(np.diff(np.r_[0, label.astype(np.int8), 0]))
    out = []
    for start, stop in zip(edges[::2], edges[1::2], strict=True):
        for ep in np.unique(episode[start:stop]):
            idx = np.flatnonzero(episode[start:stop] == ep) + start
            out.append((int(idx[0]), int(idx[-1]) + 1))
    return out


def difference_kinds(
    label: np.ndarray,
    keep: np.ndarray,
    episode: np.ndarray,
    train_steps: np.ndarray,
    *,
    rate_hz: float,
    edge_s: float,
    after_s: float,
) -> dict[str, np.ndarray]:
    """The steps where the filter's ``keep`` differs from the hand filter (``~label``), by kind."""
    steps = label.shape[0]
    kinds = {k: np.zeros(steps, dtype=bool) for k in KINDS}
    edge, after = round(edge_s * rate_hz), round(after_s * rate_hz)
    near_end = np.zeros(steps, dtype=bool)
    after_end = np.zeros(steps, dtype=bool)
    for start, stop in _runs(label, episode):
        if keep[start:stop].all():
            kinds["kept_whole"][start:stop] = True
        near_end[max(start, stop - edge) : stop] = True
        tail = np.arange(stop, min(steps, stop + after))
        after_end[tail[episode[tail] == episode[start]]] = True
    kept_bad = keep & label & train_steps
    dropped_good = ~keep & ~label & train_steps
    kinds["kept_whole"] &= kept_bad
    kinds["kept_ends"] = kept_bad & near_end & ~kinds["kept_whole"]
    kinds["kept_other"] = kept_bad & ~near_end & ~kinds["kept_whole"]
    kinds["dropped_after"] = dropped_good & after_end
    kinds["dropped_other"] = dropped_good & ~after_end
    return kinds


def mask_for(name: str, label: np.ndarray, keep: np.ndarray, kinds: dict[str, np.ndarray]) -> np.ndarray:
    base, switched = MASKS[name]
    mask = ~label if base == "hand" else keep.copy()
    for kind in switched:
        # the hand mask takes the filter's choice on these steps; the filter's mask the hand's
        mask = np.where(kinds[kind], keep if base == "hand" else ~label, mask)
    return mask


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("row", type=Path, help="an experiment folder (report.json, demos/)")
    parser.add_argument("--seeds", type=int, default=4, help="network seeds per mask (default 4)")
    parser.add_argument("--masks", default=",".join(MASKS), help="comma-separated, of: " + ", ".join(MASKS))
    parser.add_argument("--edge-s", type=float, default=1.0, help="a kept step this close to a label's end is an end")
    parser.add_argument("--after-s", type=float, default=2.0, help="a dropped step this soon after a label's end")
    parser.add_argument("--sets", default="", help="comma-separated set indices (default all)")
    args = parser.parse_args(argv)
    logging.disable(logging.WARNING)  # the runs' monitor alerts: driven through, not reported here

    from scoutd.jobs.experiment import ExperimentPlan, drive_network
    from scoutd.learning.bundle import BUNDLE_SUFFIX, save_bundle
    from scoutd.learning.monitor import calibrate_monitor
    from scoutd.learning.selection import load_sidecar
    from scoutd.learning.train import split_by_episode, train
    from scoutd.runtime.recording import load_demo_arrays
    from sim_backend.world import World

    report_path = args.row / "report.json"
    if not report_path.is_file():
        print(f"{report_path}: no experiment report there; give a sweep row's folder (rows/ROW)", file=sys.stderr)
        return 2
    names = [m for m in args.masks.split(",") if m]
    unknown = [m for m in names if m not in MASKS]
    if unknown or args.seeds < 1:
        print(
            f"unknown mask {unknown[0]!r}: use one or more of {', '.join(MASKS)}"
            if unknown
            else "--seeds must be >= 1",
            file=sys.stderr,
        )
        return 2
    plan_json = json.loads(report_path.read_text())["plan"]
    plan = ExperimentPlan(**{**plan_json, "demonstrator": tuple(tuple(p) for p in plan_json["demonstrator"])})
    test_world = World.load(plan.test_world)
    demos = sorted((args.row / "demos").glob("*.mcap"))
    if not demos:
        print(f"{args.row / 'demos'}: no recordings there; give a sweep row's folder (rows/ROW)", file=sys.stderr)
        return 2
    wanted = {int(s) for s in args.sets.split(",") if s} or set(range(len(demos)))
    out: dict = {"row": str(args.row), "seeds": args.seeds, "edge_s": args.edge_s, "after_s": args.after_s, "sets": []}
    started = time.monotonic()
    with tempfile.TemporaryDirectory() as tmp:
        for set_index, demo_path in enumerate(demos):
            if set_index not in wanted:
                continue
            demo = load_demo_arrays([demo_path])
            selection = load_sidecar(demo_path)
            label = np.asarray(demo.label, dtype=bool)
            held_out, _ = split_by_episode(demo, 0.2)
            kinds = difference_kinds(
                label,
                selection.keep,
                np.asarray(demo.episode),
                ~held_out,
                rate_hz=10.0,
                edge_s=args.edge_s,
                after_s=args.after_s,
            )
            entry = {"set": set_index, "counts": {k: int(v.sum()) for k, v in kinds.items()}, "masks": {}}
            print(f"set {set_index}: differences in the training episodes {entry['counts']}", flush=True)
            for name in names:
                masked = replace(selection, keep=mask_for(name, label, selection.keep, kinds))
                trained = train(
                    demo, masked, selection="auto", seeds=list(range(args.seeds)), epochs=plan.epochs, progress=False
                )
                calibration = calibrate_monitor(masked, trained.train_mask | trained.val_mask, demo=demo)
                mvds = []
                for index in range(args.seeds):
                    model = Path(tmp) / f"set{set_index}-{name}-{index}{BUNDLE_SUFFIX}"
                    save_bundle(model, trained, masked, calibration, network_index=index)
                    metrics, _ = drive_network(plan, model, test_world)
                    mvds.append(round(float(metrics.mean_vector_difference), 3))
                entry["masks"][name] = {
                    "train_steps": int(trained.train_mask.sum()),
                    "mvd": mvds,
                    "mean": round(float(np.mean(mvds)), 3),
                }
                print(
                    f"  {name:22s} train {int(trained.train_mask.sum())}  mvd {mvds}  mean {np.mean(mvds):.2f}",
                    flush=True,
                )
            out["sets"].append(entry)
    out["seconds"] = round(time.monotonic() - started, 1)
    write_result("sweep_masks", out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
