"""Sweeps of the main job (``sweeps/main_job/``): opt-in, run by the same runner as the paper's
tables but not by ``make ablation``; every job composes a valid config (a lever that leaves the
code takes its row with it)."""

from __future__ import annotations

import pytest

from dttd.lit.config import validate_config
from dttd.reports.__main__ import DEFAULT_SWEEPS
from dttd.reports.job_keys import compose_job_configs, identity_of
from dttd.reports.sweep import SWEEPS_DIR, expand, load_sweep
from dttd.reports.sweep_spec import override_key

MAIN_JOB_SWEEPS = sorted(
    p.relative_to(SWEEPS_DIR).with_suffix("").as_posix()
    for p in (SWEEPS_DIR / "main_job").glob("*.yaml")
)


def test_the_rotation_recipe_is_a_main_job_sweep():
    assert "main_job/rotation_recipe" in MAIN_JOB_SWEEPS


@pytest.mark.parametrize("name", MAIN_JOB_SWEEPS)
def test_a_main_job_sweep_is_opt_in_and_runs_the_main_job_at_the_cpu_scale_only(name):
    spec = load_sweep(name)
    assert spec.name not in DEFAULT_SWEEPS and name not in DEFAULT_SWEEPS  # not `make ablation`
    jobs = expand(spec, "cpu")
    assert [j.row for j in jobs] == [r.label for r in spec.rows]  # one run per row
    for job in jobs:
        assert job.overrides[0] == "experiment=cpu"  # the main job's preset, not the sweeps'
        keys = [override_key(o) for o in job.overrides]
        assert len(keys) == len(set(keys)), job.overrides
    for scale in ("smoke", "paper", "tiny"):
        assert expand(spec, scale) == []


@pytest.mark.parametrize("name", MAIN_JOB_SWEEPS)
def test_every_job_of_a_main_job_sweep_composes_a_valid_config(name):
    jobs = expand(load_sweep(name), "cpu")
    for job, cfg in zip(jobs, compose_job_configs([j.overrides for j in jobs]), strict=True):
        try:
            validate_config(cfg)
            identity_of(cfg)  # the model's constructor takes every model key
        except Exception as err:
            pytest.fail(f"{name}, row {job.row!r}: {type(err).__name__}: {err}")
