"""What this machine can do, detected (never assumed): CPU features, native bf16, the precision
``trainer.precision=auto`` resolves to."""

from __future__ import annotations

import functools
import platform
from pathlib import Path

import torch

__all__ = ["NATIVE_BF16_FLAGS", "auto_precision", "cpu_features", "cpu_has_native_bf16"]

#: CPU flags (Linux ``/proc/cpuinfo`` names) that mean bf16 matmuls run natively: AMX tiles or
#: AVX512-BF16 dot products. Without them oneDNN emulates bf16, slower than fp32.
NATIVE_BF16_FLAGS = ("amx_bf16", "avx512_bf16")


@functools.cache
def cpu_features() -> frozenset[str]:
    """The CPU's feature flags (``/proc/cpuinfo`` on Linux; empty where it cannot be read)."""
    try:
        text = Path("/proc/cpuinfo").read_text(errors="replace")
    except OSError:
        return frozenset()
    for line in text.splitlines():
        key, _, value = line.partition(":")
        if key.strip() in ("flags", "Features"):
            return frozenset(value.split())
    return frozenset()


def cpu_has_native_bf16() -> bool:
    """True when the CPU has AMX-BF16 or AVX512-BF16 (x86 Linux; False where unknown)."""
    return bool(set(NATIVE_BF16_FLAGS) & cpu_features())


def auto_precision(accelerator: str = "cpu") -> str:
    """The Lightning precision ``"auto"`` stands for on this machine.

    GPUs: ``bf16-mixed`` where the GPU supports bf16, else ``16-mixed``. CPUs: ``bf16-mixed``
    (bf16 autocast) with native bf16 (:func:`cpu_has_native_bf16`), else ``32-true``: emulated
    bf16 is several times slower than fp32. ``tests/models/test_bf16.py`` checks that bf16
    autocast keeps poses and the loss within the noise of fp32.
    """
    accelerator = str(accelerator).lower()
    if accelerator in ("gpu", "cuda") or (accelerator == "auto" and torch.cuda.is_available()):
        return "bf16-mixed" if torch.cuda.is_bf16_supported() else "16-mixed"
    return "bf16-mixed" if cpu_has_native_bf16() else "32-true"


def describe_cpu() -> str:
    """One line: processor, cores torch uses, and the bf16 verdict (for logs and benchmarks)."""
    name = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text(errors="replace").splitlines():
            if line.startswith("model name"):
                name = line.partition(":")[2].strip()
                break
    except OSError:
        pass
    flags = sorted(set(NATIVE_BF16_FLAGS) & cpu_features()) or ["none"]
    return f"{name}; {torch.get_num_threads()} threads; native bf16 flags: {', '.join(flags)}"
