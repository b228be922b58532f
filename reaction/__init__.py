"""impactgym reaction: placeholder package; its contents arrive with their issues."""
