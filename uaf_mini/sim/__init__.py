"""The simulated workcell: robot, scene, sensors, task scoring, rendering and kinematics (MuJoCo).

Imports only the master layout; the Gymnasium environment over it is :mod:`uaf_mini.env`.
"""
