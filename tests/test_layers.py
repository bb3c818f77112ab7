"""The import rules of the layers hold: imports point down only, and there are no cycles.

verbs -> jobs -> runtime/learning (-> drivers -> firmware_proto); service -> jobs, never
service -> verbs; nothing imports scoutd.cli; sim_backend never imports drivers or scoutd;
firmware_proto imports nothing of ours. Every import counts, the ones inside functions too:
a lazy import is still a dependency. The checker also runs on a small broken tree, so a
checker that finds nothing cannot pass for one that finds everything.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("firmware_proto", "odrive_proto", "drivers", "sim_backend", "scoutd")

#: (importer prefix, imported prefix, why it is forbidden)
FORBIDDEN = (
    ("scoutd.service", "scoutd.verbs", "service -> verbs: the daemon uses scoutd.jobs"),
    ("scoutd.jobs", "scoutd.verbs", "jobs -> verbs: imports point down"),
    ("scoutd.jobs", "scoutd.service", "jobs -> service: imports point down"),
    ("scoutd.runtime", "scoutd.jobs", "runtime -> jobs: imports point down"),
    ("scoutd.runtime", "scoutd.verbs", "runtime -> verbs: imports point down"),
    ("scoutd.runtime", "scoutd.service", "runtime -> service: imports point down"),
    ("scoutd.learning", "scoutd.jobs", "learning -> jobs: imports point down"),
    ("scoutd.learning", "scoutd.verbs", "learning -> verbs: imports point down"),
    ("scoutd.learning", "scoutd.service", "learning -> service: imports point down"),
    ("scoutd.learning", "scoutd.runtime", "learning is pure functions over arrays"),
    ("scoutd.learning", "scoutd.live", "learning is pure functions over arrays"),
    # The live view's channel model (scoutd.live.channels, pure mapping to Foxglove schemas) is
    # shared by the recorder and the fleet; its server and browser teleop are a front end.
    ("scoutd.runtime", "scoutd.live.server", "runtime -> a front end (the live view's server)"),
    ("scoutd.runtime", "scoutd.live.teleop", "runtime -> a front end (browser teleop)"),
    ("scoutd.live", "scoutd.verbs", "front ends do not import each other"),
    ("scoutd.live", "scoutd.service", "front ends do not import each other"),
    ("scoutd.live", "scoutd.jobs", "live -> jobs: the live view is attached by the front end that runs the job"),
    ("drivers", "scoutd", "drivers -> scoutd: imports point down"),
    ("sim_backend", "drivers", "the emulator never imports the driver it is tested against"),
    ("sim_backend", "scoutd", "the emulator never imports the runtime"),
    ("firmware_proto", "drivers", "firmware_proto imports nothing of ours"),
    ("firmware_proto", "scoutd", "firmware_proto imports nothing of ours"),
    ("firmware_proto", "sim_backend", "firmware_proto imports nothing of ours"),
    ("firmware_proto", "odrive_proto", "firmware_proto imports nothing of ours"),
    ("", "scoutd.cli", "nothing imports scoutd.cli (the console script's entry point)"),
)


def _module_name(root: Path, path: Path) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _imports(module: str, path: Path, is_package: bool, modules: set[str]) -> set[str]:
    """The modules of ours ``module`` imports (absolute names), every import statement anywhere
    in it. ``from pkg import sub`` names the submodule ``pkg.sub``; the package itself counts
    only for a name that is not a submodule (what its ``__init__`` defines)."""
    found = set()
    package = module if is_package else module.rpartition(".")[0]
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = package.split(".")
                anchor = parts[: len(parts) - (node.level - 1)]
                base = ".".join([*anchor, base] if base else anchor)
            for alias in node.names:
                found.add(f"{base}.{alias.name}" if f"{base}.{alias.name}" in modules else base)
    return {name for name in found if name in modules and name != module}


def import_graph(root: Path, packages=PACKAGES) -> dict[str, set[str]]:
    """Module -> the modules of ours it imports, for every .py file of ``packages`` under ``root``."""
    files = {}
    for package in packages:
        for path in sorted((root / package).rglob("*.py")):
            files[_module_name(root, path)] = path
    return {module: _imports(module, path, path.name == "__init__.py", set(files)) for module, path in files.items()}


def _matches(name: str, prefix: str) -> bool:
    return prefix == "" or name == prefix or name.startswith(prefix + ".")


def layer_violations(graph: dict[str, set[str]]) -> list[str]:
    out = []
    for module, imported in sorted(graph.items()):
        for target in sorted(imported):
            for importer, forbidden, why in FORBIDDEN:
                if _matches(module, importer) and _matches(target, forbidden) and not _matches(module, forbidden):
                    out.append(f"{module} imports {target} ({why})")
    return out


def import_cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected groups of more than one module (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    groups = []

    def visit(node: str) -> None:
        index[node] = low[node] = len(index)
        stack.append(node)
        on_stack.add(node)
        for nxt in graph.get(node, ()):
            if nxt not in index:
                visit(nxt)
                low[node] = min(low[node], low[nxt])
            elif nxt in on_stack:
                low[node] = min(low[node], index[nxt])
        if low[node] == index[node]:
            group = []
            while True:
                top = stack.pop()
                on_stack.discard(top)
                group.append(top)
                if top == node:
                    break
            if len(group) > 1:
                groups.append(sorted(group))

    for node in sorted(graph):
        if node not in index:
            visit(node)
    return groups


def test_the_repository_keeps_the_layer_rules():
    assert layer_violations(import_graph(REPO)) == []


def test_there_are_no_import_cycles_among_our_modules():
    assert import_cycles(import_graph(REPO)) == []


def _fake_tree(root: Path, files: dict[str, str]) -> Path:
    for name, text in files.items():
        path = root / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    return root


@pytest.mark.parametrize(
    "files, expected",
    [
        (
            {
                "scoutd/__init__.py": "",
                "scoutd/service/__init__.py": "",
                "scoutd/verbs/__init__.py": "",
                "scoutd/verbs/run.py": "",
                "scoutd/service/daemon.py": "def f():\n    from scoutd.verbs.run import x\n",
            },
            "scoutd.service.daemon imports scoutd.verbs.run",
        ),
        (
            {
                "scoutd/__init__.py": "",
                "scoutd/cli.py": "",
                "scoutd/verbs/__init__.py": "",
                "scoutd/verbs/run.py": "from scoutd import cli\n",
            },
            "scoutd.verbs.run imports scoutd.cli",
        ),
        (
            {
                "firmware_proto/__init__.py": "",
                "firmware_proto/framing.py": "from ..drivers import scout\n",
                "drivers/__init__.py": "",
                "drivers/scout.py": "",
            },
            "firmware_proto.framing imports drivers.scout",
        ),
        (
            {
                "sim_backend/__init__.py": "",
                "sim_backend/world.py": "import scoutd.robot\n",
                "scoutd/__init__.py": "",
                "scoutd/robot.py": "",
            },
            "sim_backend.world imports scoutd.robot",
        ),
    ],
)
def test_the_checker_finds_a_broken_rule_in_a_fake_tree(tmp_path, files, expected):
    found = layer_violations(import_graph(_fake_tree(tmp_path, files)))
    assert any(line.startswith(expected) for line in found), found


def test_the_checker_finds_a_cycle_in_a_fake_tree(tmp_path):
    root = _fake_tree(
        tmp_path,
        {
            "scoutd/__init__.py": "",
            "scoutd/a.py": "from scoutd import b\n",
            "scoutd/b.py": "def f():\n    import scoutd.c\n",
            "scoutd/c.py": "from .a import thing\n",
        },
    )
    assert import_cycles(import_graph(root)) == [["scoutd.a", "scoutd.b", "scoutd.c"]]
