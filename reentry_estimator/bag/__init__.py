"""rosbag2 MCAP bags: reading (layout, framing, reader, messages, cdr), writing (writer, schemas, qos) and
their errors (errors); no ROS node here."""
