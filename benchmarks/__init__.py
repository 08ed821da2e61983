"""Timed comparisons; each writes JSON under benchmarks/results/ (never asserted in tests)."""
