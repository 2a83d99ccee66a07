"""The planner service: global routes and local trajectories."""
