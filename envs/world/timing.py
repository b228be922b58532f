"""The world's clocks: the PyBullet step and the fine grid of the impact subsystem and the sensors."""

from __future__ import annotations

__all__ = ["BINS_PER_STEP", "BIN_DT_S", "WORLD_DT_S"]

WORLD_DT_S = 1e-3  # PyBullet step (docs/design.md section 4: 1 kHz)
BIN_DT_S = 25e-6  # fine grid of the impact subsystem and the sensor input, 40 kHz
BINS_PER_STEP = round(WORLD_DT_S / BIN_DT_S)  # bins per world step
