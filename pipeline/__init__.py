"""sumodrive: pipeline."""
