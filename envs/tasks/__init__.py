"""Tasks: each owns its scene, scenario, reward, success and info (the protocol, the packing task)."""
