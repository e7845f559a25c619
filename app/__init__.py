"""Arborist application: settings, database, services, API, jobs and CLI."""

__version__ = "0.1.0"
