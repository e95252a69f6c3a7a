"""flexlink_ros: the small shared helpers every flexlink node uses.

One concept per module:

- :mod:`flexlink_ros.topics`      relative topic names and the joint name (the topic contract).
- :mod:`flexlink_ros.qos`         QoS profiles per kind of data, and why.
- :mod:`flexlink_ros.params`      declared parameters with descriptors and range checks.
- :mod:`flexlink_ros.validation`  checks for incoming messages and a per-reason rejection counter.
- :mod:`flexlink_ros.state_msg`   the estimated state in a labelled ``Float64MultiArray``.
- :mod:`flexlink_ros.diagnostics` ROS-free loop statistics and a ~1 Hz diagnostics publisher.
- :mod:`flexlink_ros.node_main`   ``run(node_factory)``: init, spin, clean shutdown, exit code.

Conventions for node modules (so ``flexlink-bringup --composed`` can compose them):
a module ``<pkg>/<name>_node.py`` defines one ``rclpy.node.Node`` subclass whose ``__init__``
accepts ``**node_kwargs`` and passes them to ``Node.__init__`` (``cli_args``, ``namespace``, ...),
and ``main(args=None)`` which returns ``flexlink_ros.node_main.run(ThatClass, args)``.
A node that must make its output safe when stopped (a plant zeroing its torque) defines
``on_shutdown(self)``; a node that finishes by itself sets ``self.exit_code`` (see node_main).
"""
