"""torchrl_defog.envs"""
