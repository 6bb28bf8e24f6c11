#!/usr/bin/env bash
# GPU check: the test suite on CUDA (device-agnostic tests read DEFOG_TEST_DEVICE) and the
# paper-size training benchmark on the GPU. Run it on a CUDA machine from the repository root,
# inside the project's environment:  bash benchmarks/gpu_check.sh
set -euo pipefail
cd "$(dirname "$0")/.."
python -c "import torch, sys; sys.exit(0 if torch.cuda.is_available() else 'no CUDA device here')"
python -c "import torch; print('device:', torch.cuda.get_device_name(0), '| torch', torch.__version__)"
export DEFOG_TEST_DEVICE=cuda
python -m pytest -q -x tests/trainers/test_scale.py tests/envs/test_frame_drop.py tests/data/test_sampler.py \
    tests/modules tests/eval/test_sweep.py -p no:cacheprovider
python benchmarks/bench_model.py --device cuda --configs small paper \
    --variants dt defog defog_fused defog_bf16 --repeats 5 --steps 10 --no-inference
