"""Run ``defog ARGS...`` or ``benchmarks/results.py ARGS...`` with every training step slowed down,
so that a test can send a signal from outside while a training runs.

    python _slow_steps.py SECONDS defog ARGS...
    python _slow_steps.py SECONDS results ARGS...

Each step sleeps SECONDS first; the first step of each training prints ``TRAINING <pid>`` on
stdout (the pid of the process that trains: a worker of results.py's pool).
"""
import importlib.util
import os
import sys
import time
from pathlib import Path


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
    if target == "defog":
        from torchrl_defog.cli import main as defog

        return defog(args)
    path = Path(__file__).resolve().parents[1] / "benchmarks" / "results.py"
    spec = importlib.util.spec_from_file_location("results_script", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.main(args)


if __name__ == "__main__":
    sys.exit(main())
