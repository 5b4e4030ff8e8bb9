# No experiment logger (console output and the run's files only).
