"""Scoring one scenario: step and tracking metrics (metrics), loss terms (losses), and the
linearised closed loop (stability)."""
