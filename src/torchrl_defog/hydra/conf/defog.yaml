# The entry point's config: python -m torchrl_defog.hydra [preset=NAME] [method=NAME] [path=value ...]
# The schema (defog_schema) and the preset / method options are made by torchrl_defog.hydra.register()
# from torchrl_defog.configs.PRESETS and the method registry; the override paths are in docs/guides/hydra.md.
defaults:
  - defog_schema
  - _self_
  - preset: hopper-medium-small
  - method: defog
  - experiment: null

hydra:
  job:
    name: defog
  # outputs/<preset>/<method>/seed<seed>[/<other overrides>]: the same command finds the same run
  # again (and continues it); a single run and the same cell of a grid share their directory
  run:
    dir: outputs/${hydra.runtime.choices.preset}/${hydra.runtime.choices.method}/seed${seed}${defog.run_suffix:${hydra.overrides.task}}
  sweep:
    dir: outputs
    subdir: ${hydra.runtime.choices.preset}/${hydra.runtime.choices.method}/seed${seed}${defog.run_suffix:${hydra.overrides.task}}
