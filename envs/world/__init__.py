"""The simulated world of one env: the PyBullet facade, the impact world's step, structure and sensing."""
