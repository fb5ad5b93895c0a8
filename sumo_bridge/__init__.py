"""sumodrive: sumo_bridge."""
