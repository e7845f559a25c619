"""Ingest: turn a recording in any supported form into posed camera-frame frames."""
