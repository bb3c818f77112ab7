"""The robot's install without torch, against the install with it (what every robot needed
before bundles were safetensors).

Figures:
* size on disk of a fresh virtual environment with the base install (``pip install .``), and of
  the same environment after adding the ``train`` extra (torch), and their ratio;
* start-up of ``scoutctl run`` to its first wheel command, in a fresh process each time: import
  the command line, load and check the bundle, open the emulated robot, build the policy and
  compute the first command. Once from a safetensors bundle in the base environment (numpy only),
  once from the same model as an old torch bundle in the environment with torch (torch is
  imported and reads it): the path every run took before. Median of several runs each.

Run: ``.venv/bin/python bench/base_install.py [--runs N]``; writes bench/results/base_install.json.
Needs the package registry (or pip's cache) to build the environments.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import venv
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from _common import write_result  # noqa: E402  (bench scripts run from a checkout)

# What the child does: everything `scoutctl run MODEL --sim` does before its first tick.
FIRST_COMMAND = r"""
import time, sys
t_start = float(sys.argv[2])
import scoutd.cli  # what the console script imports first
from scoutd.learning.bundle import load_bundle, policy_from_bundle
from scoutd.robot import open_robot, sim_url
bundle = load_bundle(sys.argv[1])
policy = policy_from_bundle(bundle)
robot = open_robot(sim_url("straight-wall", seed=1, link="bench-startup"))
state = robot.driver.read_state()
command = policy.step([float(r) for r in state.sonar_ranges_in], 0.0)
t_first = time.time()
robot.close()
print(t_first - t_start, "torch" in sys.modules)
"""


def du(path: Path) -> int:
    total = 0
    for dirpath, _, files in os.walk(path):
        for name in files:
            p = Path(dirpath) / name
            if not p.is_symlink():
                total += p.stat().st_size
    return total


def make_env(where: Path, source: Path) -> Path:
    venv.EnvBuilder(with_pip=True).create(where)
    python = where / "bin" / "python"
    subprocess.run(
        [str(python), "-m", "pip", "install", "-q", "-c", str(ROOT / "constraints.txt"), str(source)], check=True
    )
    return python


def copy_tree(dest: Path) -> Path:
    files = subprocess.run(
        ["git", "-C", str(ROOT), "ls-files", "--cached", "--others", "--exclude-standard"],
        check=True,
        capture_output=True,
        text=True,
    ).stdout.split()
    for name in files:
        if (ROOT / name).is_file():
            (dest / name).parent.mkdir(parents=True, exist_ok=True)
            (dest / name).write_bytes((ROOT / name).read_bytes())
    return dest


def startup(python: Path, model: Path, runs: int, cwd: Path) -> dict:
    times, torch_loaded = [], set()
    for _ in range(runs):
        import time

        start = time.time()
        out = subprocess.run(
            [str(python), "-c", FIRST_COMMAND, str(model), repr(start)],
            check=True,
            capture_output=True,
            text=True,
            cwd=cwd,
        ).stdout.split()
        times.append(float(out[0]))
        torch_loaded.add(out[1] == "True")
    return {
        "median_s": statistics.median(times),
        "min_s": min(times),
        "runs": runs,
        "torch_imported": sorted(torch_loaded),
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=5, help="fresh processes per start-up figure (default 5)")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="bench-base-") as tmp:
        tmp = Path(tmp)
        source = copy_tree(tmp / "src")
        print("building the base environment (no torch) ...", file=sys.stderr)
        python = make_env(tmp / "env", source)
        base_bytes = du(tmp / "env")
        # A model, trained here with the developer's torch, saved both ways.
        models = tmp / "models"
        models.mkdir()
        subprocess.run(
            [sys.executable, "-c", TRAIN_BOTH, str(models)],
            check=True,
            cwd=tmp,
            env={**os.environ, "PYTHONPATH": str(ROOT)},
            stdout=subprocess.DEVNULL,
        )
        base = startup(python, models / "wall.safetensors", args.runs, tmp)
        print("adding the train extra (torch) ...", file=sys.stderr)
        subprocess.run(
            [str(python), "-m", "pip", "install", "-q", "-c", str(ROOT / "constraints.txt"), f"{source}[train]"],
            check=True,
        )
        full_bytes = du(tmp / "env")
        legacy = startup(python, models / "wall.pt", args.runs, tmp)
    figures = {
        "base_install_mb": base_bytes / 1e6,
        "install_with_torch_mb": full_bytes / 1e6,
        "base_over_with_torch": base_bytes / full_bytes,
        "startup_to_first_command": {
            "safetensors_numpy": base,
            "torch_legacy": legacy,
            "ratio": base["median_s"] / legacy["median_s"],
        },
    }
    print(
        f"base install {figures['base_install_mb']:.0f} MB vs {figures['install_with_torch_mb']:.0f} MB with torch "
        f"= {figures['base_over_with_torch']:.2f} of it"
    )
    print(
        f"start-up to the first command: {base['median_s'] * 1000:.0f} ms (safetensors, numpy) vs "
        f"{legacy['median_s'] * 1000:.0f} ms (torch bundle through torch) = "
        f"{figures['startup_to_first_command']['ratio']:.2f}"
    )
    print(f"wrote {write_result('base_install', figures)}")
    return 0


TRAIN_BOTH = r"""
import sys
from pathlib import Path
import torch
from scoutd.cli import main
from scoutd.learning.bundle import load_bundle
out = Path(sys.argv[1])
assert main(["demo", "--sim", "--episodes", "1", "--episode-time", "30", "--out", str(out / "demo"), "--json"]) == 0
demo = next((out / "demo").glob("*.mcap"))
assert main(["train", str(demo), "--out", str(out / "wall.safetensors"), "--seeds", "1", "--epochs", "5",
             "--json"]) == 0
b = load_bundle(out / "wall.safetensors")
b.pop("file_format")
t = lambda v: torch.from_numpy(v)
b["weights"] = [{k: t(v) for k, v in layer.items()} for layer in b["weights"]]
b["normalisation"] = {k: t(v) for k, v in b["normalisation"].items()}
for k in ("input_low", "input_high", "characteristic_vector"):
    b[k] = t(b[k])
torch.save(b, out / "wall.pt")
"""

if __name__ == "__main__":
    raise SystemExit(main())
