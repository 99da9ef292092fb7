"""Rendering the photographs with Mitsuba 3 through the kembla camera model."""
