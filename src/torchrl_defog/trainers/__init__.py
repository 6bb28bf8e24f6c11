"""torchrl_defog.trainers"""
