"""Physics of the VSHP plant and the grid (pure Python/numpy, per unit on the VSHP base)."""
