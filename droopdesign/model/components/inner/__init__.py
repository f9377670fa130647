"""Inner control components (the ideal source, the PI loops)."""
