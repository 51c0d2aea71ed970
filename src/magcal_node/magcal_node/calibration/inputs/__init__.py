"""What a fit takes in: the samples, their checks and the resolved request.

``CalibrationData`` (``data``), the free-mode sample set (``sample_set``), the
input checks of ``fit`` (``checks``) and the request they resolve (``context``).
"""
