"""Routes on the map: planned-route types, the drivable road graph and the global planner."""
