"""flexlink_common: what every layer shares, ROS-free and free of flexlink imports.

- :mod:`flexlink_common.topics`       topic names, joint name and message types of one rig (the contract).
- :mod:`flexlink_common.validation`   checks of incoming samples and messages, a rejection counter.
- :mod:`flexlink_common.throttle`     a log throttle decided before anything is formatted.
- :mod:`flexlink_common.config_files` where preset files (``config/*.yaml``) are found.
- :mod:`flexlink_common.ready_file`   readiness of a process that is not a node (a JSON file).
- :mod:`flexlink_common.lazy_exports` a package's public names loaded on first use (PEP 562).
- :mod:`flexlink_common.compiled_calls` a numba kernel's compiled function, called without its dispatcher.

They sit below both ``flexlink_control`` and ``flexlink_plant`` because both use them (the
estimate gate rejects a message the same way a node does; the plant loop throttles its logs),
and those two packages must not depend on each other.
"""
