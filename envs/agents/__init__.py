"""Scripted agents that drive the tasks (the IMU paper's protocol controller, the placing policy)."""
