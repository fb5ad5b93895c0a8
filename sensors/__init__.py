"""sumodrive: sensors."""
