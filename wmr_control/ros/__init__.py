"""What the nodes share with rclpy: parameters, message conversions, running and stopping."""
