"""sumodrive: tests."""
