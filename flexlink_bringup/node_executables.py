"""Where the node executables are: the colcon install (ament index) or the venv (ROS-free).

``colcon build`` installs the console scripts in ``<prefix>/lib/flexlink/`` and registers the
package in the ament index, which is where ``ros2 run flexlink <node>`` looks; ``pip install -e``
puts them in the venv's ``bin`` next to the interpreter.
"""
from __future__ import annotations

import importlib
import inspect
import shutil
import sys
from importlib.metadata import PackageNotFoundError, distribution
from pathlib import Path

__all__ = ["PACKAGE", "find_executable", "node_class"]

PACKAGE = "flexlink"


def find_executable(name: str) -> str:
    """Absolute path of node executable ``name``.

    Looks in the ament index's ``lib/flexlink`` first (if ``AMENT_PREFIX_PATH`` has flexlink),
    then next to the running interpreter, then on ``PATH``.
    """
    try:
        from ament_index_python.packages import PackageNotFoundError as AmentNotFound
        from ament_index_python.packages import get_package_prefix
        try:
            candidate = Path(get_package_prefix(PACKAGE)) / "lib" / PACKAGE / name
            if candidate.exists():
                return str(candidate)
        except (AmentNotFound, ValueError, KeyError, OSError):  # OSError: no AMENT_PREFIX_PATH
            pass
    except ImportError:
        pass
    candidate = Path(sys.executable).parent / name
    if candidate.exists():
        return str(candidate)
    found = shutil.which(name)
    if found:
        return found
    raise FileNotFoundError(
        f"node executable {name!r} not found in the ament index (lib/{PACKAGE}), next to "
        f"{sys.executable} or on PATH: install the package (make venv, or colcon build and "
        "source install/setup.bash)")


def node_class(name: str):
    """The ``rclpy.node.Node`` subclass behind console script ``name`` (for composition).

    Reads the script's entry point (``module:main``) from the installed distribution and returns
    the Node subclass defined in that module (``NODE_CLASS`` if the module sets one).
    """
    from rclpy.node import Node
    try:
        eps = distribution(PACKAGE).entry_points
    except PackageNotFoundError as exc:
        raise FileNotFoundError(f"package {PACKAGE!r} is not installed") from exc
    matches = [ep for ep in eps if ep.group == "console_scripts" and ep.name == name]
    if not matches:
        raise FileNotFoundError(f"no console script {name!r} in package {PACKAGE!r}")
    module = importlib.import_module(matches[0].value.split(":")[0])
    if hasattr(module, "NODE_CLASS"):
        return module.NODE_CLASS
    classes = [c for _, c in inspect.getmembers(module, inspect.isclass)
               if issubclass(c, Node) and c is not Node and c.__module__ == module.__name__]
    if len(classes) != 1:
        raise TypeError(f"{module.__name__} must define exactly one Node subclass (or set "
                        f"NODE_CLASS) to be composed; found {[c.__name__ for c in classes]}")
    return classes[0]
