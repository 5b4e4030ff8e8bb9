# A given list of jobs as one batch (the sweep runner's launcher path; see
# src/hydra_plugins/dttd_job_list_sweeper/job_list_sweeper.py).
_target_: hydra_plugins.dttd_job_list_sweeper.job_list_sweeper.JobListSweeper
jobs_file: ???
