"""Test plans: schema, fields, refusals, CPU placement."""
