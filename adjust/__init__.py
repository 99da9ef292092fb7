"""kembla's mathematical core: camera model, rotations, network, bundle adjustment, datum,
covariance and precision (docs/adjustment.md). Imports nothing from render, measure or
experiments."""
