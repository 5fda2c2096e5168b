"""The Rerun side of a run: what goes to recording.rrd (built from the run's tables after it, or
streamed while it runs for --live; in parts, each written by a process
of its own: parts.py, part.py), how the viewer lays it out, and the viewer itself driven headless
(for tests, screenshots and `hil-bench view`)."""
