"""What a calibration is: its models, frames, orientations and interference terms.

linear12 (``linear12``) and the Ørsted model (``orsted``) with their Jacobians,
the catalog of models and methods (``catalog``), rotation and non-orthogonality
matrices (``geometry``), the polar split ``M = R K`` (``frames``), the
autopilots' orientations, the interference terms and the parameter indexing.
"""
