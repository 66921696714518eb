"""The maze surrogate: the real maze task, BFs, LS-planning and calibration on a kinematic model
of the primitives (surrogate_model), for fast study only.

Rule: imports ``experiments.config``, run/runfile and analysis/ (curves); nothing else of
experiments/.
"""
