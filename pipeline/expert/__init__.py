"""The privileged expert: lane following along the dense route, hazards, and nudging
past obstacles."""
