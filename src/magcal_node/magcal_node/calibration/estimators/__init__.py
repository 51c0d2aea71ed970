"""The estimators of ``fit``: vector, scalar, Ørsted and thin shell.

Each returns an ``Estimate`` (``estimate``), which ``fit`` assembles into
the one result.
"""
