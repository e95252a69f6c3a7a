"""flexlink_plant: the plant runtime, ROS-free (never imports rclpy or message packages).

One module per concept:

- :mod:`flexlink_plant.driver`          the ``Driver`` interface a rig (simulated or real) implements.
- :mod:`flexlink_plant.plant_loop`      ``PlantLoop``: pacing, start gate, safety, stamping over a driver.
- :mod:`flexlink_plant.plant_safety`    ``PlantSafety``: command checks, limits, watchdog, stale commands.
- :mod:`flexlink_plant.safety`          ``SafetySupervisor``: limits, rate limit, watchdog, e-stop latch.
- :mod:`flexlink_plant.stale_command`   the rule that no command from before a stall is applied.
- :mod:`flexlink_plant.pacer`           absolute-deadline pacing of the loop thread.
- :mod:`flexlink_plant.sample_stamp`    sample stamps (monotonic, one time base per mode).
- :mod:`flexlink_plant.velocity_filter` hub velocity from encoder counts.
- :mod:`flexlink_plant.loop_statistics` loop period statistics and the status levels.
- :mod:`flexlink_plant.realtime`        the real-time set-up of a process (SCHED_FIFO, memory lock).

The ROS node that publishes a plant's samples is in ``flexlink_ros`` (``sim_node``,
``hw_bridge_node``); the drivers are in ``flexlink_sim`` and ``flexlink_hw``.
"""
