"""Run ``defog ARGS...`` with every training step slowed down, so that a test can send a signal
from outside while a training runs.

    python _slow_steps.py SECONDS ARGS...

Each step sleeps SECONDS first; the first step prints ``TRAINING <pid>`` on stdout.
"""
import os
import sys
import time


def main() -> int:
    pause, args = float(sys.argv[1]), sys.argv[2:]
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
    from torchrl_defog.cli import main as defog

    return defog(args)

if __name__ == "__main__":
    sys.exit(main())
