"""The HTTP API: thin routes over ``app.services``. Only ``app.main`` imports this package."""
