"""trainer.precision=auto: bf16 only where the CPU has it natively, read from /proc/cpuinfo."""

from __future__ import annotations

import pytest
from omegaconf import OmegaConf

from dttd.jobs.run import resolve_precision
from dttd.utils import hardware


@pytest.fixture
def flags(monkeypatch):
    def set_flags(*names: str) -> None:
        monkeypatch.setattr(hardware, "cpu_features", lambda: frozenset(names))

    return set_flags


@pytest.mark.parametrize(
    ("cpu_flags", "expected"),
    [
        (("avx2", "fma"), "32-true"),  # AVX2 only: bf16 is emulated, slower than fp32
        (("avx2", "avx512f", "avx512_bf16"), "bf16-mixed"),
        (("avx2", "amx_tile", "amx_bf16"), "bf16-mixed"),
        ((), "32-true"),  # nothing readable: never assume bf16
    ],
)
def test_auto_precision_follows_the_cpu_flags(flags, cpu_flags, expected):
    flags(*cpu_flags)
    assert hardware.auto_precision("cpu") == expected
    cfg = OmegaConf.create({"accelerator": "cpu", "precision": "auto", "max_epochs": 1})
    resolved = resolve_precision(cfg)
    assert resolved.precision == expected
    assert cfg.precision == "auto"  # the composed config is left as written


def test_an_explicit_precision_is_kept(flags):
    flags("amx_bf16")
    cfg = OmegaConf.create({"accelerator": "cpu", "precision": "32-true"})
    assert resolve_precision(cfg).precision == "32-true"


def test_cpu_features_reads_this_machines_flags():
    hardware.cpu_features.cache_clear()
    found = hardware.cpu_features()
    assert isinstance(found, frozenset)
    with open("/proc/cpuinfo") as f:
        text = f.read()
    if "flags" in text:  # x86 Linux: the real flags, one of which every x86-64 CPU has
        assert "sse2" in found
    assert "native bf16 flags" in hardware.describe_cpu()
