"""Run ``defog ARGS...`` (or ``defog-hydra ARGS...``) with every training step slowed down, so that
a test can send a signal from outside while a training runs.

    python _slow_steps.py SECONDS defog ARGS...
    python _slow_steps.py SECONDS hydra ARGS...

Each step sleeps SECONDS first; the first step prints ``TRAINING <pid>`` on stdout.
"""
import os
import sys
import time
from pathlib import Path

# not tests/ first on the path: its hydra/ (the tests of the Hydra entry point) would hide Hydra
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]


def main() -> int:
    pause, target, args = float(sys.argv[1]), sys.argv[2], sys.argv[3:]
    from torchrl_defog.trainers import OfflineTrainer, recipe

    class Slow(OfflineTrainer):
        def __init__(self, *a, **kw):
            super().__init__(*a, **kw)
            self._said = False
            self.register_op("pre_step", self._slow)

        def _slow(self, tr):
            if not self._said:
                self._said = True
                print(f"TRAINING {os.getpid()}", flush=True)
            time.sleep(pause)

    recipe.OfflineTrainer = Slow
    if target == "hydra":
        from torchrl_defog.hydra import main as defog_hydra

        return defog_hydra(args)
    from torchrl_defog.cli import main as defog

    return defog(args)

if __name__ == "__main__":
    sys.exit(main())
