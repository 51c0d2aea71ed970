"""Numerics the estimators share, knowing no model.

Small dense factorizations (``dense``), robust statistics and weights
(``robust``), linearized robust least squares (``solver``).
"""
