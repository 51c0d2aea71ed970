"""What a data set determines and how well: bounds, budgets, references.

Cramér-Rao bounds (``crlb``), observability, the uncertainty budget and the
references' certificates (``budget``, ``certificate``), reference screening,
the heading error a calibration leaves (``heading``).
"""
