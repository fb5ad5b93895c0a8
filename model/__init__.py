"""sumodrive: model."""
