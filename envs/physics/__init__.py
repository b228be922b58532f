"""Physics laws with their sources: contact law, impact subsystem, materials and drive vibration."""
