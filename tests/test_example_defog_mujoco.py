import importlib.util
import sys
from pathlib import Path


def test_defog_mujoco_example_runs(tmp_path):
    path = Path(__file__).parents[1] / "examples" / "defog_mujoco.py"
    spec = importlib.util.spec_from_file_location("defog_mujoco_example", path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # dataclasses resolve annotations through it
    spec.loader.exec_module(mod)
    # tiny: a small dataset is made by hand first so the example reuses it
    from torchrl_defog.datasets import generate_dataset

    generate_dataset("hopper", "medium", steps=800, out=tmp_path)
    out = mod.main(["--data-root", str(tmp_path), "--steps", "6", "--finetune-steps", "4",
                    "--warmup-steps", "2", "--batch-size", "4", "--hidden", "16", "--n-layer", "1",
                    "--eval-rates", "0,0.8", "--eval-episodes", "1"])
    rows = out["sweep"].summary()
    assert [r["drop_rate"] for r in rows] == [0.0, 0.8]
    # the finetune stage froze the trunk
    trainable = {n for n, p in out["policy"].named_parameters() if p.requires_grad}
    assert trainable and all(("drop_span" in n) or ("action_layer" in n) for n in trainable)
