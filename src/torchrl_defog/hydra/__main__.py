"""``python -m torchrl_defog.hydra``: the Hydra entry point (see :mod:`torchrl_defog.hydra.app`)."""
from torchrl_defog.hydra.app import main

if __name__ == "__main__":
    main()
