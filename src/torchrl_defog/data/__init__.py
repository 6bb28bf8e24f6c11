"""torchrl_defog.data"""
