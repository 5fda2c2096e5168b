"""Judging a finished run: metrics, criteria, the reactions faults should produce, device checks, stalls."""
