"""Closed-loop evaluation: a checkpoint (or the operator) as an agent of
:func:`uaf_mini.rollout.rollout_batch`, the resumable ``uaf eval`` and the diagnostics of its
trials.
"""
