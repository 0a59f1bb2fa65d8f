"""Adapters for RL libraries; each needs its library (``pip install terl-wrappers[sb3]``)."""
