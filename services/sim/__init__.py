"""The simulated campus: the robot driver for everything that runs without a robot."""
