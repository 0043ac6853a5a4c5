"""The estimation core: plain Python and numpy, no ROS import anywhere below here."""
