"""Learning from a master dataset: the masking loader, augmented ACT, the frozen encoder,
the privileged diagnostic and their training. Never imports the simulator, the operator or the
recorder (``tests/test_architecture.py``).
"""
