"""Calibration in operation, in orbit and over time.

An attitude and a field model instead of a coil: the front door is
:func:`.operation.fit.fit_operation`, its steps in ``steps``; the orbit's
fits (``orbit``) and calibrations over time (``windows``).
"""
