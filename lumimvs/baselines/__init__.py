"""Baselines run through the same MVS: the full-on photo, and albedo + normal from photometric stereo."""
