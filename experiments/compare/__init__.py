"""`lsf compare`: LS fusion against single-LS agents over seeds (agents), run through the pool,
fusion's rows optionally reused from existing runs (reuse); their curves, statistics and report.

Rule: imports run/, parallel/ and analysis/; never bench/ or maze_study/.
"""
