"""What runs many sessions or none: identification, conformance, measurements, replay, the pytest plugin."""
