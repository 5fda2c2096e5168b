"""The Rerun side of a run: what is streamed to recording.rrd (in parts, each written by a process
of its own: parts.py, part.py), how the viewer lays it out, and the viewer itself driven headless
(for tests, screenshots and `hil-bench view`)."""
