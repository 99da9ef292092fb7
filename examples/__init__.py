"""The example projects, installed as package data (kembla.shipped)."""
