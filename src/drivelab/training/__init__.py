"""Training: the Lightning modules and the run bookkeeping (metrics.json, resume)."""
