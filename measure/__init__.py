"""Measuring target image coordinates with OpenCV (issue 5)."""
