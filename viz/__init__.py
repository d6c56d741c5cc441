"""Visualisation: Rerun logging and matplotlib figures."""
