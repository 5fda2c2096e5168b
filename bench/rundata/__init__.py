"""A run's data: the telemetry stream, its tables, the CAN logs, the Rerun recording."""
