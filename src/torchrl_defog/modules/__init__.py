"""torchrl_defog.modules"""
