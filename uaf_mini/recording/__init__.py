"""Writing a master dataset: the emulated operator's episodes recorded into a
LeRobotDataset (:mod:`.record`), crash-safe through the episode journal (:mod:`.journal`).
"""
