"""torchrl_defog.eval"""
