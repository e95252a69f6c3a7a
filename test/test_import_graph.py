"""The import graph of the product packages (docs/design.md, "What may import what").

Read from the source with the standard library's ``ast``, so a lazy import inside a function
counts as much as one at the top of a module:

- **layers**: a package imports only packages of a lower layer (never a peer, never a higher one);
- **ROS only in ROS modules**: rclpy, rcl_*/rmw*/rosidl* and message packages (``*_msgs``,
  ``*_srvs``, ...) only in ``flexlink_ros`` and ``flexlink_bringup``;
- **no import cycle anywhere**: the module graph has no strongly connected component of more
  than one module (Tarjan's algorithm);
- and, by running it: each ROS-free package, every module of it, imports in a fresh interpreter
  without rclpy or a message package ending up in ``sys.modules``.
"""
from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent

#: package -> layer; a package may import only packages of a strictly lower layer.
LAYERS = {
    "flexlink_common": 0,    # topic names, message checks, throttle, presets: shared by all
    "flexlink_model": 1,     # physics
    "flexlink_control": 2,   # estimators, controllers (ROS-free)
    "flexlink_plant": 2,     # the plant runtime: Driver, PlantSafety, PlantLoop (ROS-free)
    "flexlink_sim": 3,       # the simulated rig as a driver; offline runs
    "flexlink_hw": 4,        # real drivers, UDP protocol, device emulator (runs the simulated rig)
    "flexlink_ros": 5,       # ROS plumbing, node runtime, the loop's nodes
    "flexlink_bringup": 6,   # system description, plan, supervisor, CLI; display/record nodes
    "flexlink": 7,           # the Python facade
}
#: The packages that may import rclpy and message packages.
ROS_PACKAGES = {"flexlink_ros", "flexlink_bringup"}
ROS_FREE = sorted(set(LAYERS) - ROS_PACKAGES - {"flexlink"})
#: rosbags reads and writes bag files in pure Python (no rclpy): allowed where runs are read back
#: (identification from recorded runs, the report, the recorder, the facade's read_bag).
ROSBAGS_PACKAGES = {"flexlink_sim", "flexlink_bringup", "flexlink"}

_ROS_PREFIXES = ("rclpy", "rcl_", "rmw", "rosidl", "rosgraph_msgs", "launch")
_ROS_SUFFIXES = ("_msgs", "_srvs", "_interfaces", "_actions")


def _is_ros(top: str) -> bool:
    return top.startswith(_ROS_PREFIXES) or top.endswith(_ROS_SUFFIXES)


def _packages() -> list[str]:
    return sorted(p.name for p in ROOT.iterdir()
                  if p.name in LAYERS and (p / "__init__.py").is_file())


def _modules() -> dict[str, Path]:
    """Every module of the product packages: dotted name -> file."""
    found = {}
    for package in _packages():
        for path in sorted((ROOT / package).rglob("*.py")):
            parts = path.relative_to(ROOT).with_suffix("").parts
            found[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return found


MODULES = _modules()


def _imported_names(module: str, path: Path) -> set[str]:
    """Every dotted name ``module`` imports, at the top or inside a function."""
    is_package = path.name == "__init__.py"
    names = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = module.split(".")
                base = base[:len(base) - node.level + (1 if is_package else 0)]
                source = ".".join(base + ([node.module] if node.module else []))
            else:
                source = node.module
            for alias in node.names:
                # 'from P import m' of a submodule m imports P.m (P itself is initialised
                # already when P is the importer's own package); of any other name, P.
                submodule = f"{source}.{alias.name}"
                names.add(submodule if submodule in MODULES else source)
    return names


def _graph() -> dict[str, set[str]]:
    """module -> the product modules it imports. Importing ``P.m`` from outside package ``P``
    runs ``P/__init__.py`` first, so that is an edge too."""
    graph = {}
    for module, path in MODULES.items():
        targets = set()
        for name in _imported_names(module, path):
            if name in MODULES:
                targets.add(name)
                top = name.split(".")[0]
                if top != module.split(".")[0]:
                    targets.add(top)
        targets.discard(module)
        graph[module] = targets
    return graph


def _strongly_connected(graph: dict[str, set[str]]) -> list[list[str]]:
    """Tarjan's strongly connected components (iterative), those of more than one node."""
    index, low, on_stack, stack, components = {}, {}, set(), [], []
    for root in sorted(graph):
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = len(index)
        stack.append(root)
        on_stack.add(root)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is not None:
                if child not in index:
                    index[child] = low[child] = len(index)
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(graph[child]))))
                elif child in on_stack:
                    low[node] = min(low[node], index[child])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[node])
            if low[node] == index[node]:
                component = []
                while True:
                    member = stack.pop()
                    on_stack.discard(member)
                    component.append(member)
                    if member == node:
                        break
                if len(component) > 1:
                    components.append(sorted(component))
    return components


def _third_party(module: str) -> set[str]:
    return {name.split(".")[0] for name in _imported_names(module, MODULES[module])
            if not name.split(".")[0] in LAYERS}


def test_every_product_package_has_a_layer():
    unplaced = [p.name for p in ROOT.iterdir()
                if p.name.startswith("flexlink") and (p / "__init__.py").is_file()
                and p.name not in LAYERS]
    assert unplaced == [], f"give {unplaced} a layer in LAYERS (and docs/design.md)"


@pytest.mark.parametrize("package", _packages())
def test_a_package_imports_only_lower_layers(package):
    bad = sorted(f"{module} imports {target}"
                 for module, targets in _graph().items() if module.split(".")[0] == package
                 for target in targets
                 if target.split(".")[0] != package
                 and LAYERS[target.split(".")[0]] >= LAYERS[package])
    assert bad == [], "\n".join(bad)


@pytest.mark.parametrize("package", ROS_FREE)
def test_ros_imports_only_in_ros_packages(package):
    bad = sorted(f"{module} imports {top}" for module in MODULES
                 if module.split(".")[0] == package
                 for top in _third_party(module) if _is_ros(top))
    assert bad == [], "\n".join(bad)


def test_rosbags_only_where_runs_are_read_back():
    bad = sorted(module for module in MODULES
                 if "rosbags" in _third_party(module)
                 and module.split(".")[0] not in ROSBAGS_PACKAGES)
    assert bad == [], bad


#: The one cycle left at the package move: the bring-up's CLI module imports the experiment
#: runner lazily, which imports the CLI module's private helpers back. The bring-up split of
#: issue 26 removes it; test_the_bringup_cycle_is_gone then passes and this entry goes.
BRINGUP_CYCLE = ["flexlink_bringup.bringup", "flexlink_bringup.experiment_runs"]


def _cycles() -> list[list[str]]:
    graph = _graph()
    assert sum(map(len, graph.values())) > 100, "the import graph came out empty: parser broken"
    return _strongly_connected(graph)


def test_no_import_cycle():
    cycles = [c for c in _cycles() if c != BRINGUP_CYCLE]
    assert cycles == [], "import cycles (strongly connected modules):\n" + "\n".join(
        " <-> ".join(c) for c in cycles)


@pytest.mark.xfail(strict=True, reason="the bring-up split (issue 26) removes this cycle; "
                   "when it passes, delete BRINGUP_CYCLE and this marker")
def test_the_bringup_cycle_is_gone():
    assert BRINGUP_CYCLE not in _cycles()


def test_the_cycle_finder_finds_a_cycle():
    # The same finder on a graph with a known cycle (b -> c -> d -> b) and a self-contained tail:
    # a finder that never reports anything would make test_no_import_cycle pass vacuously.
    graph = {"a": {"b"}, "b": {"c"}, "c": {"d"}, "d": {"b", "e"}, "e": set()}
    assert _strongly_connected(graph) == [["b", "c", "d"]]


@pytest.mark.parametrize("package", ROS_FREE)
def test_ros_free_package_imports_without_rclpy(package):
    # Every module of the package in a fresh interpreter: what a notebook or an offline tool
    # pays. Lazy imports inside functions are not run here; the ast test above covers them.
    modules = sorted(m for m in MODULES if m.split(".")[0] == package)
    code = ("import importlib, sys\n"
            f"for m in {modules!r}: importlib.import_module(m)\n"
            "bad = sorted(m for m in sys.modules if m.split('.')[0].startswith(('rclpy', 'rcl_',"
            " 'rmw', 'rosidl')) or m.split('.')[0].endswith(('_msgs', '_srvs', '_interfaces')))\n"
            "print(' '.join(bad))\n")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          cwd=ROOT, timeout=300)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "", f"{package} pulled in: {done.stdout.strip()}"
