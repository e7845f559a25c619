"""Clustering of ground-removed maps into tree candidates."""
