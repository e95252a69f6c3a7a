"""The ``estop`` / ``reset_estop`` services (std_srvs/Trigger) of both plants, in one place.

``estop`` latches the stop of :class:`flexlink_plant.plant_safety.PlantSafety` (zero torque, drive
disabled); ``reset_estop`` releases it, or refuses with a message naming what still persists.
"""
from __future__ import annotations

from typing import Callable

__all__ = ["create_estop_services"]


def create_estop_services(node, plant, lock, after_estop: Callable[[], None] | None = None):
    """Offer ``estop`` and ``reset_estop`` on ``node`` for ``plant`` (a PlantSafety).

    ``lock`` guards the plant's state; ``after_estop`` runs under it once the stop is latched
    (e.g. write zero torque to the device at once instead of at the next period).
    """
    from std_srvs.srv import Trigger

    def on_estop(_request, response):
        with lock:
            response.success, response.message = plant.estop()
            if after_estop is not None:
                after_estop()
        node.get_logger().error("EMERGENCY STOP latched: zero torque until reset_estop")
        return response

    def on_reset(_request, response):
        with lock:
            response.success, response.message = plant.reset()
        node.get_logger().warning(f"reset_estop: {response.message}")
        return response

    return (node.create_service(Trigger, "estop", on_estop),
            node.create_service(Trigger, "reset_estop", on_reset))
