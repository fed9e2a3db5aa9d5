"""The ROS 2 nodes: one Node subclass per module, thin (messages <-> core calls)."""
