"""torchrl_defog.datasets"""
