"""Settings dataclasses: every parameter once, with unit, source and range (validated on load)."""
