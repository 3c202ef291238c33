"""Condition monitoring: each asset's health from what every cycle measures, its trend, and
the advisories that warn before it fails (docs/health.md)."""
