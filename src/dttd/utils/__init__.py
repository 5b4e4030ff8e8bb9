"""Small helpers of the entry points (console output)."""
