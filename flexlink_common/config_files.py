"""Where the package's preset files live: ``config/<name>.yaml`` of the source tree or of the
installed package's share directory.

ROS-free (the ament index is optional), so offline tools and nodes find presets the same way.
"""
from __future__ import annotations

from pathlib import Path

__all__ = ["config_path"]


def config_path(name: str) -> Path:
    """Path of a preset file.

    Parameters
    ----------
    name : str
        A YAML file path (returned as it is when the file exists), or a preset name such as
        ``mpc_test1`` (``.yaml`` optional), looked up in ``config/`` of the source tree, then of
        the installed package's share directory.

    Raises
    ------
    ValueError
        If no such file exists; the message lists where it looked.
    """
    direct = Path(name)
    if direct.suffix in (".yaml", ".yml") and direct.is_file():
        return direct
    file_name = name if name.endswith((".yaml", ".yml")) else f"{name}.yaml"
    candidates = [Path(__file__).resolve().parent.parent / "config" / file_name]
    try:
        from ament_index_python.packages import get_package_share_directory
        candidates.append(Path(get_package_share_directory("flexlink")) / "config" / file_name)
    except Exception:  # the ament index is optional for offline use
        pass
    for candidate in candidates:
        if candidate.is_file():
            return candidate
    raise ValueError(f"preset {name!r} not found (looked in {[str(c) for c in candidates]})")
