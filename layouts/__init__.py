"""Example factory layouts shipped with minifab (package data)."""
