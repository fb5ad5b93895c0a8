"""sumodrive: networks."""
