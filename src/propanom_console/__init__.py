"""propanom-console: the graph's live view in a browser, and a Foxglove bridge.

``model`` (what the page shows, from CDR bytes), ``codec`` (batch decoding), ``server``
(aiohttp: the page and its WebSocket) and ``foxglove_bridge`` import no rclpy; ``node`` is
the ROS 2 node and the ``propanom-console`` entry point. docs/graph.md, "Live view:
propanom-console and Foxglove", describes them.
"""
