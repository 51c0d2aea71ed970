"""Calibration files: YAML read and written exactly, atomic writes."""
