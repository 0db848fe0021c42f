"""The emulated VR operator: an agent that reads only ``env.privileged_state()``, with its head gaze."""
