"""Headless experiments reproducing the papers, on the simulated twins."""
