"""Geometry: rigid transforms and the one box convention (the only place boxes are converted)."""
