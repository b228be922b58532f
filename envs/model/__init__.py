"""The robot-model layer: robot specs and URDFs, kinematics, dynamics and the joint controller.

The bottom layer of ``envs``: it loads no PyBullet, and ``detection`` imports it too (the
momentum observer's and the gravity compensation's models come from the same specs and URDFs).
"""
