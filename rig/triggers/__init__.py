"""Trigger outputs: focus (half-press) and release lines for camera channels, fired all at once."""
