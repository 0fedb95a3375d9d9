"""The browser front ends: `diffforce explore` (explore.py)."""
