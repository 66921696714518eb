"""The benchmarks and measures: the simulator against the C driver (sim, scenarios, c_driver,
meta), the episode profile, learning curves, a maze run per stage, the cost model, the
connection of the primitives, and the paper runs' summary.

Rule: imports run/, analysis/ and the layers below; never parallel/, compare/ or maze_study/.
"""
