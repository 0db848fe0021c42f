"""Analyses of the simulator, the operator and evaluated trials: the operator's transport
modes, camera visibility and the pressure signal-to-noise ratio.
"""
