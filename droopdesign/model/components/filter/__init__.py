"""Filter components (none, the LC filter)."""
