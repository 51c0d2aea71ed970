"""The calibration library: models, estimators, bounds and files (numpy and scipy only)."""
