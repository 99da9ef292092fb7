"""The shipped studies, installed as package data (kembla.shipped)."""
