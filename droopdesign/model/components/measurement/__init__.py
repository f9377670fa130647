"""Measurement components (the low-pass, the E-PLL chains)."""
