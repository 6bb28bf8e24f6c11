"""Run ``defog train ARGS...`` and SIGKILL this very process at a chosen point.

    python _kill_driver.py MODE VALUE -- ARGS...

MODE / VALUE:

- ``step N``: right after the optimiser step that makes ``trainer.step == N``, before that step's
  logs and checkpoint;
- ``save K:F``: in the K-th ``torch.save`` of this process (a checkpoint, ``main.pt`` or
  ``final.pt`` being written), after writing the fraction F of its bytes to the temp file;
- ``time T``: T seconds after training starts, wherever the process is (steps take at least
  10 ms here, so that T lands inside training);
- ``none 0``: no kill (steps slowed as for ``time``).

SIGKILL cannot be caught: no ``finally``, no ``end`` hook, no atexit runs, as with ``kill -9``.
"""
import io
import os
import signal
import sys
import threading
import time


def _kill():
    os.kill(os.getpid(), signal.SIGKILL)


def main() -> int:
    mode, value = sys.argv[1], sys.argv[2]
    assert sys.argv[3] == "--"
    args = sys.argv[4:]
    import torch

    from torchrl_defog.cli import main as defog
    from torchrl_defog.trainers.trainer import OfflineTrainer

    fire, train = OfflineTrainer._fire, OfflineTrainer.train
    if mode == "step":
        n = int(value)

        def fire_kill(self, stage, *a):
            if stage == "post_optim" and self.step == n:
                _kill()
            return fire(self, stage, *a)

        OfflineTrainer._fire = fire_kill
    elif mode == "save":
        k, frac = value.split(":")
        k, frac = int(k), float(frac)
        real_save, calls = torch.save, [0]

        def save_kill(obj, f, *a, **kw):
            calls[0] += 1
            if calls[0] != k:
                return real_save(obj, f, *a, **kw)
            buf = io.BytesIO()
            real_save(obj, buf, *a, **kw)
            data = buf.getvalue()
            f.write(data[: int(len(data) * frac)])
            f.flush()
            _kill()

        torch.save = save_kill
    elif mode in ("time", "none"):
        t = float(value)

        def fire_slow(self, stage, *a):
            if stage == "pre_step":
                time.sleep(0.01)
            return fire(self, stage, *a)

        def train_timed(self):
            if mode == "time":
                timer = threading.Timer(t, _kill)
                timer.daemon = True
                timer.start()
            return train(self)

        OfflineTrainer._fire = fire_slow
        OfflineTrainer.train = train_timed
    else:
        raise SystemExit(f"unknown mode {mode!r}")
    return defog(["train", *args])


if __name__ == "__main__":
    sys.exit(main())
