"""rosbag2 MCAP bags: reading (reader, messages), writing (writer, schemas, qos); no ROS node here."""
