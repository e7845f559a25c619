"""File formats of recordings and of what the project writes (one module per format)."""
