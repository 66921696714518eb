"""One run: the episode loop (runner), where it starts (resume: new, resumed or branched),
checkpoints and their digests, signals, status, progress lines, recorded poses, and the run file
(runfile/, the one package that writes and reads it).

Rule: imports ``experiments.config`` and the layers below (robot, tasks, lsf) only; never
parallel/, analysis/, compare/, bench/ or maze_study/.
"""
