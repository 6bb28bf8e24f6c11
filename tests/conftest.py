"""Suite-wide settings: one torch thread per test process.

The suite runs with ``pytest -n 2`` on 2 cores; tiny models gain nothing from intra-op threads
and two workers with two threads each oversubscribe the machine (10-30x slower matmuls).
"""
import os

os.environ.setdefault("MUJOCO_GL", "egl")

import torch

torch.set_num_threads(1)
