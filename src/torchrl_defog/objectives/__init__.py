"""torchrl_defog.objectives"""
