"""The pure control core: numpy and the standard library only, never rclpy.

Time enters as an explicit ``t`` or ``dt`` argument; nothing here reads a clock.
"""
