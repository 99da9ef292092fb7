"""Measuring target image coordinates with OpenCV."""
