"""wmr_sim: the simulated robot (pure plant model, closed-loop simulator, and its ROS node)."""
