"""impactgym detection: placeholder package; its contents arrive with their issues."""
