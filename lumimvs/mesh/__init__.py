"""Surfaces from fused oriented points (screened Poisson)."""
