"""What machine a timing comes from: CPU model and ISA (``/proc/cpuinfo``, as ``lscpu`` shows them), cores,
torch version and threads. Every benchmark prints :func:`describe` first; BENCHMARKS.md tables
carry it."""
from __future__ import annotations

import os

from torchrl_defog.devices import cpu_flags, cpu_model  # the probe precision="auto" and the bf16 check use

#: ISA features that decide the speed of the kernels these benchmarks time
FEATURES = ("avx2", "fma", "avx512f", "avx512_bf16", "amx_bf16", "amx_tile")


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
