"""Codecs and files without rclpy: the serial protocol's frames, rosbag2-layout MCAP bags."""
