"""What machine a timing comes from: CPU model and ISA (from ``lscpu`` / ``/proc/cpuinfo``), cores,
torch version and threads. Every benchmark prints :func:`describe` first; BENCHMARKS.md tables
carry it."""
from __future__ import annotations

import os
import platform
import subprocess

#: ISA features that decide the speed of the kernels these benchmarks time
FEATURES = ("avx2", "fma", "avx512f", "avx512_bf16", "amx_bf16", "amx_tile")


def cpu_model() -> str:
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True, timeout=10).stdout
        for line in out.splitlines():
            if line.startswith("Model name"):
                return line.split(":", 1)[1].strip()
    except (OSError, subprocess.SubprocessError):
        pass
    return platform.processor() or "unknown CPU"


def cpu_flags() -> set:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("flags"):
                    return set(line.split(":", 1)[1].split())
    except OSError:
        pass
    return set()


def isa() -> str:
    flags = cpu_flags()
    have = [f for f in FEATURES if f in flags]
    missing = [f for f in ("avx512f", "avx512_bf16", "amx_bf16") if f not in flags]
    return " ".join(have) + (f" (no {', '.join(missing)})" if missing else "")


def describe(threads=None) -> str:
    import torch

    threads = torch.get_num_threads() if threads is None else threads
    return (f"CPU: {cpu_model()}, {os.cpu_count()} cores, ISA: {isa()}; torch {torch.__version__}, "
            f"{threads} thread(s)")


if __name__ == "__main__":
    print(describe())
