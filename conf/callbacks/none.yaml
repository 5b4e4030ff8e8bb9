# No callbacks (no checkpoints, no decay, the plain progress bar).
