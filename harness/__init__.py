"""The harness: reference renders with Mitsuba 3, scoring, reports, gates, benchmarks."""
__version__ = "0.1.0"
