"""Reading finished or live runs: the figures (Figs. 4-7, curves, top view), rendering, which runs
may be mixed in one figure, the maze success of the greedy evaluations and the goal touched while
learning.

Rule: reads run files through run/runfile and the config; never imports the runner, resume,
checkpoints or parallel/, compare/, bench/, maze_study/.
"""
