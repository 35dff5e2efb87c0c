"""Estimating the periods of a demonstration video."""
