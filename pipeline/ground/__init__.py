"""Ground removal: one RANSAC plane (the paper) or a terrain-following ground model."""
