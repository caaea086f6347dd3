"""Figures: the only layer that imports matplotlib. Loaded on first use."""
