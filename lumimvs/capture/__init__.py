"""Captures: the on-disk format of photos under patterns, built-in scenes, and the virtual lightstage."""

from lumimvs.capture.format import Capture, CheckReport, PatternSet, check_capture, load_capture

__all__ = ["Capture", "CheckReport", "PatternSet", "check_capture", "load_capture"]
