"""A consumer slower than a rate-0 source, for tests/test_multiprocess.py: it subscribes the
sensor frames as the project's nodes do (keep-all), sleeps ``delay`` s in each callback,
and prints how many frames it got once it has ``expected`` or ``deadline`` s have passed.

    python tests/slow_consumer.py DELAY_S EXPECTED DEADLINE_S
"""

from __future__ import annotations

import sys
import time


def main(delay_s: float, expected: int, deadline_s: float) -> int:
    import rclpy
    from rclpy.node import Node

    from propanom_sim.ros import interfaces

    rclpy.init()
    node = Node("slow_consumer")
    got = [0]

    def on_frame(_msg) -> None:
        got[0] += 1
        time.sleep(delay_s)

    topic = interfaces.SENSORS
    node.create_subscription(
        topic.msg_class(), topic.name, on_frame, topic.qos.subscription_profile()
    )
    end = time.monotonic() + deadline_s
    while got[0] < expected and time.monotonic() < end:
        rclpy.spin_once(node, timeout_sec=0.1)
    print(f"slow consumer received {got[0]}", flush=True)
    node.destroy_node()
    rclpy.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main(float(sys.argv[1]), int(sys.argv[2]), float(sys.argv[3])))
