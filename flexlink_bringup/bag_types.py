"""The message types our bags hold, for rosbags (ROS-free): ROS 2 Jazzy's plus flexlink_msgs.

``flexlink_msgs/msg/LinkState`` (``estimated_state``, ``true_state``) is no Jazzy type, so
rosbags learns it from its definition, the ``.msg`` file that ``make venv`` installs with the
package (``<prefix>/share/flexlink_msgs/msg/``). The writer stores every definition in the bag
(rosbag2 version 9: ``message_definitions`` in sqlite3, the schema records in mcap), so a reader
with only rosbags decodes our bags without this module: ``AnyReader([bag])`` builds its types
from the bag itself.
"""
from __future__ import annotations

import os
import sys
from functools import lru_cache
from pathlib import Path

from rosbags.typesys import Stores, get_types_from_msg, get_typestore

__all__ = ["FLEXLINK_TYPES", "message_definition", "typestore"]

#: Our own message types: name -> file under ``share/`` of an install prefix.
FLEXLINK_TYPES = {"flexlink_msgs/msg/LinkState": "flexlink_msgs/msg/LinkState.msg"}


def _prefixes() -> list[Path]:
    """Install prefixes to look in: those of ``AMENT_PREFIX_PATH`` (colcon), then the venv's."""
    paths = [Path(p) for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    return paths + [Path(sys.prefix)]


def message_definition(msgtype: str) -> str:
    """The ``.msg`` text of one of :data:`FLEXLINK_TYPES`, from the installed package.

    Raises
    ------
    KeyError
        ``msgtype`` is not one of ours.
    FileNotFoundError
        The package is not installed in any prefix (``make venv`` builds it).
    """
    relative = FLEXLINK_TYPES[msgtype]
    tried = [prefix / "share" / relative for prefix in _prefixes()]
    for path in tried:
        if path.is_file():
            return path.read_text()
    raise FileNotFoundError(f"{msgtype}: no {relative} in {', '.join(map(str, tried))}; "
                            "`make venv` builds and installs flexlink_msgs (interfaces/build.sh)")


@lru_cache(maxsize=None)
def typestore():
    """ROS 2 Jazzy's typestore with our types registered (one instance per process)."""
    store = get_typestore(Stores.ROS2_JAZZY)
    types = {}
    for msgtype in FLEXLINK_TYPES:
        types.update(get_types_from_msg(message_definition(msgtype), msgtype))
    store.register(types)
    return store
