"""`NAME=NUMBER` command-line items (--set, --perturb), parsed the same way by every program."""

from __future__ import annotations


def parse_numbers(items: list[str], flag: str) -> dict[str, float]:
    """{name: value}; ValueError naming the flag, what was expected and what came."""
    out: dict[str, float] = {}
    for item in items:
        name, sep, value = item.partition("=")
        try:
            if not sep or not name:
                raise ValueError
            out[name] = float(value)
        except ValueError:
            raise ValueError(f"{flag}: expected NAME=NUMBER, got {item!r}") from None
    return out
