"""Tasks: start pose, per-step reward and termination (crawl, turn-left, turn-right, maze)."""
