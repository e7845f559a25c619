"""The job system: kinds and their handlers, the worker loop, the executor factory."""
