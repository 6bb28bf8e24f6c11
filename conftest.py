"""Collection rules for the whole repository (pytest reads this before tests/ and src/)."""
import importlib.util

# torchrl_defog.hydra needs the `hydra` extra (pip install -e ".[test,hydra]"); without it its
# modules (and their doctests) are not collected, and tests/hydra skips itself.
collect_ignore_glob = [] if importlib.util.find_spec("hydra") else ["src/torchrl_defog/hydra/*"]
