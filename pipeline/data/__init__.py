"""Data collection: the expert drives routes and 2 Hz frames are recorded; dataset statistics."""
