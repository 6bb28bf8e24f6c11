"""Golden runs: tiny trainings of every method and stage, their checkpoints hashed tensor by tensor.

A reshape of the training code must change no result. Record the hashes before the change,
check them after, on the same machine (the same CPU and torch: other kernels round differently):

    python benchmarks/golden.py --record benchmarks/golden.json     # before
    python benchmarks/golden.py --check benchmarks/golden.json      # after: exit 1 on any difference

Runs (all tiny, seeds fixed, about a minute on 2 cores): ``defog`` with its freeze-trunk stage,
``dt``, ``td3bc``, ``td3bc_masked``, ``defog`` + an online stage, ``defog`` on predicted fills (a
tiny dynamics model, trained first, fills the dropped frames), an Atari (Breakout) DeFog run and a
two-process DDP run (gloo, ``torchrun``). For every ``*.pt`` a run writes, every tensor of
the checkpoint (policy, optimiser, sampler, hooks) is hashed (sha256 of dtype, shape and bytes);
``step``, ``stage`` and ``config`` are compared as values.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import os
import platform
import subprocess
import sys
import tempfile
from pathlib import Path

import torch

ONLINE = dict(online_steps=4, online_updates_per_rollout=2, eval_max_steps=30, online_buffer_size=5,
              online_frames_per_batch=10)


def _runs(mujoco_root: str, atari_root: str, predictor: str) -> dict:
    from torchrl_defog.configs import get_preset

    def tiny(**kw):
        return get_preset("tiny", dataset_root=mujoco_root, logger="none", **kw)

    return {
        "defog": tiny(),
        "defog_deterministic": tiny(head="deterministic", steps=6, finetune_steps=4),
        "dt": tiny(method="dt"),
        "td3bc": tiny(method="td3bc", steps=8, td3bc_batch_size=32, td3bc_hidden=32),
        "td3bc_masked": tiny(method="td3bc_masked", steps=8, td3bc_batch_size=32, td3bc_hidden=32),
        "defog_online": tiny(**ONLINE),
        "dt_online": tiny(method="dt", **ONLINE),
        # long spans (finetune at 0.9) and many mask draws: the fills are read under many masks
        "defog_predicted": tiny(predictor=predictor, steps=30, finetune_steps=20, update_interval=3,
                                finetune_drop_rate=0.9),
        "atari_defog": get_preset(
            "breakout-expert-small", dataset_root=atari_root, hidden=16, n_layer=1, n_head=1, context_len=4,
            batch_size=2, steps=3, finetune_steps=2, warmup_steps=1, update_interval=2, logger="none",
            checkpoint_every=0,
        ),
    }


def _hash_tree(obj, prefix: str, out: dict) -> None:
    if isinstance(obj, torch.Tensor):
        t = obj.detach().cpu().contiguous().reshape(-1)
        h = hashlib.sha256(f"{obj.dtype}{tuple(obj.shape)}".encode())
        h.update(t.view(torch.uint8).numpy().tobytes() if t.numel() else b"")
        out[prefix] = h.hexdigest()[:16]
    elif isinstance(obj, dict):
        for k in sorted(obj, key=str):
            _hash_tree(obj[k], f"{prefix}/{k}", out)
    elif isinstance(obj, (list, tuple)):
        for i, v in enumerate(obj):
            _hash_tree(v, f"{prefix}/{i}", out)
    elif isinstance(obj, (int, float, str, bool)) or obj is None:
        out[prefix] = repr(obj)


def _fingerprint(run_dir: Path) -> dict:
    from torchrl_defog.trainers import load_checkpoint

    files = {}
    for pt in sorted(run_dir.glob("*.pt")):
        ck = load_checkpoint(pt)
        tensors: dict = {}
        # config.json / logs may gain fields over time; the tensors and the schedule may not move
        _hash_tree({k: v for k, v in ck.items() if k not in ("config",)}, "", tensors)
        files[pt.name] = tensors
    return files


def _train_predictor(root: Path, path: Path) -> Path:
    from torchrl_defog.data import load_dataset
    from torchrl_defog.datasets import dataset_id_for
    from torchrl_defog.trainers.dynamics import DynamicsConfig, train_dynamics

    data = load_dataset(dataset_id_for("hopper", "medium"), root=root)
    model, report = train_dynamics(data, DynamicsConfig(hidden=16, depth=2, ensemble_size=2, steps=40, batch_size=64,
                                                        horizon=5), progress=False)
    model.save(path, report=report)
    return path


def _hash_dynamics(path: Path) -> dict:
    """The model's tensors (its report holds CPU seconds, which vary)."""
    out: dict = {}
    _hash_tree(torch.load(path, weights_only=True, map_location="cpu")["state_dict"], "", out)
    return out


def run_all(work: Path) -> dict:
    from torchrl_defog.datasets import generate_dataset
    from torchrl_defog.datasets.atari import collect_atari_dataset
    from torchrl_defog.trainers.recipe import train_run

    mujoco_root, atari_root = work / "minari", work / "atari"
    generate_dataset("hopper", "medium", steps=1500, out=mujoco_root)
    collect_atari_dataset("breakout", "expert", episodes=2, max_episode_steps=120, out=atari_root, seed=3)
    predictor = _train_predictor(mujoco_root, work / "dynamics.pt")
    result = {"dynamics": {"dynamics.pt": _hash_dynamics(predictor)}}
    for name, cfg in _runs(str(mujoco_root), str(atari_root), str(predictor)).items():
        print(f"[golden] {name}", flush=True)
        train_run(cfg, work / name, progress=False)
        result[name] = _fingerprint(work / name)
    print("[golden] ddp (torchrun, 2 processes, gloo)", flush=True)
    cmd = [
        sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
        "-m", "torchrl_defog.cli", "train", "--preset", "tiny", "--dataset-root", str(mujoco_root),
        "--logger", "none", "--out", str(work / "ddp"), "--no-progress",
        "--steps", "6", "--finetune-steps", "4", "--checkpoint-every", "0",
    ]
    proc = subprocess.run(cmd, env={**os.environ, "OMP_NUM_THREADS": "1"}, capture_output=True, text=True,
                          timeout=600)
    if proc.returncode:
        raise SystemExit(f"ddp run failed:\n{proc.stderr[-3000:]}")
    result["ddp"] = _fingerprint(work / "ddp")
    return result


def machine() -> dict:
    model = ""
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True).stdout
        model = next((ln.split(":", 1)[1].strip() for ln in out.splitlines() if ln.startswith("Model name")), "")
    except OSError:
        pass
    from torchrl_defog.devices import cpu_flags

    # the ISA too: two CPUs of one model name (AMD EPYC with and without AVX-512) round differently
    isa = " ".join(f for f in ("avx2", "fma", "avx512f", "avx512_bf16", "amx_bf16") if f in cpu_flags())
    return {"cpu": model or platform.processor(), "isa": isa, "torch": torch.__version__,
            "python": platform.python_version()}


def compare(ref: dict, new: dict, added: list = None) -> list:
    """Differences between two fingerprints, one line each (empty: bit for bit equal). Files only
    in the new runs are not differences: they go to ``added``."""
    diffs = []
    for run in sorted(set(ref) | set(new)):
        a, b = ref.get(run), new.get(run)
        if a is None or b is None:
            diffs.append(f"{run}: only in {'recorded' if b is None else 'new'} runs")
            continue
        for f in sorted(set(a) | set(b)):
            if f not in a and added is not None:
                added.append(f"{run}/{f}")
                continue
            if f not in a or f not in b:
                diffs.append(f"{run}/{f}: only in {'recorded' if f not in b else 'new'} files")
                continue
            for key in sorted(set(a[f]) | set(b[f])):
                if key not in a[f] and added is not None:  # a new entry (e.g. a new stats field)
                    added.append(f"{run}/{f}{key}")
                    continue
                if a[f].get(key) != b[f].get(key):
                    diffs.append(f"{run}/{f}{key}: {a[f].get(key)} -> {b[f].get(key)}")
    return diffs


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument("--record", metavar="JSON", help="write the fingerprints here")
    g.add_argument("--check", metavar="JSON", help="compare against these fingerprints")
    p.add_argument("--work", default=None, help="scratch directory (default: a temporary one)")
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(args.work or tmp)
        runs = run_all(work)
    if args.record:
        Path(args.record).write_text(json.dumps({"machine": machine(), "runs": runs}, indent=1, sort_keys=True))
        n = sum(len(t) for r in runs.values() for t in r.values())
        print(f"recorded {len(runs)} runs, {n} entries -> {args.record}")
        return 0
    ref = json.loads(Path(args.check).read_text())
    if ref["machine"] != machine():
        print(f"note: recorded on {ref['machine']}, checking on {machine()}: other kernels may round differently")
    added: list = []
    diffs = compare(ref["runs"], runs, added)
    for d in diffs[:50]:
        print("DIFF", d)
    if added:
        print(f"new files / entries (not in the record, not compared): {', '.join(added)}")
    n = sum(len(t) for r in runs.values() for t in r.values())
    print(f"{len(diffs)} differences in {len(runs)} runs ({n} entries)")
    return 1 if diffs else 0


if __name__ == "__main__":
    sys.exit(main())
