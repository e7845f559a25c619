"""Job handlers: each turns typed parameters into service and pipeline calls."""
