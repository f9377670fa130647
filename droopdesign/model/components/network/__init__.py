"""Network treatments (algebraic, dynamic R-L)."""
