"""A rosbag2 writer for raw CDR messages, built on ``rosbags`` (ROS-free).

Wraps ``rosbags.rosbag2.Writer(path, version=9)`` with what a recorder needs:

- connections registered lazily per topic with their message definitions
  (Jazzy's and ours: :func:`flexlink_bringup.bag_types.typestore`), so any reader can
  deserialise the bag;
- raw CDR bytes written as they were received (no deserialise/serialise round trip);
- per-topic message counts;
- :meth:`commit` for sqlite3: rosbags commits the sqlite transaction only on ``close()``, so a
  recorder that is SIGKILLed would lose everything. Committing every ``commit_period`` bounds
  the loss to that tail. (A bag whose writer never reached ``close()`` has no ``metadata.yaml``
  and ``rosbags`` cannot open it without one; the committed rows are in the ``.db3`` for
  recovery, e.g. ``ros2 bag reindex``. mcap files get their summary on close only.)
- :meth:`close` is idempotent.
"""
from __future__ import annotations

from pathlib import Path
from typing import Sequence

from rosbags.interfaces import Qos
from rosbags.rosbag2 import StoragePlugin, Writer

from flexlink_bringup import bag_types

__all__ = ["RawBagWriter", "STORAGES"]

STORAGES = {"sqlite3": StoragePlugin.SQLITE3, "mcap": StoragePlugin.MCAP}


class RawBagWriter:
    """Writes raw CDR messages to a new rosbag2 directory.

    Parameters
    ----------
    path : str or Path
        Bag directory; must not exist yet (rosbags never overwrites).
    storage : {"sqlite3", "mcap"}
    """

    def __init__(self, path: str | Path, storage: str = "sqlite3"):
        if storage not in STORAGES:
            raise ValueError(f"storage must be one of {', '.join(STORAGES)}, got {storage!r}")
        self.path = Path(path)
        if self.path.exists():
            raise FileExistsError(f"bag directory {self.path} exists already; rosbags does not "
                                  "overwrite, choose a new path")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.storage = storage
        self.typestore = bag_types.typestore()
        self._writer = Writer(self.path, version=9, storage_plugin=STORAGES[storage])
        self._writer.open()
        self._connections = {}
        self.counts: dict[str, int] = {}
        self.closed = False

    def knows_type(self, msgtype: str) -> bool:
        """True if the typestore has ``msgtype`` (e.g. ``"std_msgs/msg/Float64"``)."""
        return msgtype in self.typestore.fielddefs

    def has_topic(self, topic: str) -> bool:
        """True once ``topic`` was registered with :meth:`add_topic`."""
        return topic in self._connections

    def add_topic(self, topic: str, msgtype: str, qos: Sequence[Qos] = ()) -> None:
        """Register ``topic`` (absolute name) with its type before writing to it."""
        if topic in self._connections:
            return
        if not self.knows_type(msgtype):
            raise KeyError(f"message type {msgtype!r} of {topic} is neither a Jazzy type nor ours "
                           "(flexlink_bringup.bag_types)")
        self._connections[topic] = self._writer.add_connection(
            topic, msgtype, typestore=self.typestore, offered_qos_profiles=list(qos))
        self.counts[topic] = 0

    def write(self, topic: str, timestamp_ns: int, cdr: bytes) -> None:
        """Append one raw CDR message received at ``timestamp_ns``."""
        self._writer.write(self._connections[topic], int(timestamp_ns), cdr)
        self.counts[topic] += 1

    def commit(self) -> None:
        """Make what was written so far durable (sqlite3); no-op for mcap."""
        storage = self._writer.storage
        conn = getattr(storage, "conn", None)   # rosbags' Sqlite3Writer keeps its connection here
        if conn is not None:
            conn.commit()

    def close(self) -> None:
        """Write metadata.yaml and close the storage (safe to call twice)."""
        if not self.closed:
            self.closed = True
            self._writer.close()
