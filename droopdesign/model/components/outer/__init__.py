"""Outer control components (the droop law)."""
