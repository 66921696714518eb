"""LS fusion: the engine, the learning strategies and the learners they wrap."""
