"""Fleet scale: many recordings re-estimated on a dask.distributed cluster (``estimate``)."""
