"""Thin rclpy adapters around the core: messages and parameters in, core calls, messages out."""
