"""The message layer, below the nodes and the offline path: topics (names, resolution, remaps) and
convert (messages <-> core values). It imports the message packages, never rclpy or the nodes."""
