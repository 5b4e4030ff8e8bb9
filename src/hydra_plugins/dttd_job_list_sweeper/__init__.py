"""Hydra plugin of the DTTD platform: the job-list sweeper (``hydra/sweeper=job_list``)."""
