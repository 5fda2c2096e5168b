"""The bench's foundation: names, events, outcomes, lifetimes, percentiles, shipped resources."""
