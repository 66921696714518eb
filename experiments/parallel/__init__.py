"""Many runs at once: jobs, the process pool and its workers, Ray, the stop signals of a batch,
and run_many (batch), which reports how each finished run ended.

Rule: imports run/ (a worker runs the runner) and analysis/ (to describe finished runs), and
``experiments.config``; never compare/, bench/ or maze_study/.
"""
