"""Gravity and focal priors for COLMAP (``ctrlc colmap``): conventions (numpy), per-image priors
(numpy), the database (pycolmap, the ``[colmap]`` extra) and structure-from-motion runs with
their errors against ground truth (pycolmap). See ``conventions.py`` for the frames."""
