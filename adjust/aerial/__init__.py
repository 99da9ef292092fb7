"""Aerial triangulation by the methods before and beside the bundle (Faig 1976 ch. 4-7):
stereo models formed by relative orientation, their block adjustment as independent
models (PAT-M-7 / SPACE-M, PAT-M43), strips formed from consecutive models and adjusted
by polynomials, and the image refinement of aerial photographs."""
