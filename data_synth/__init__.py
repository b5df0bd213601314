"""Synthetic recordings with a planted answer, independent of any flow solver (tests, notebooks, README)."""
