"""Design: gains that meet the droop specifications with the best damping margin (SPEC §5)."""
