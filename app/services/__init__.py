"""The service layer: keyword-only functions on a session. The only place that commits."""
