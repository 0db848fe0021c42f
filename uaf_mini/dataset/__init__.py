"""Reading a master dataset: its uaf metadata (:mod:`.metadata`, the one reader of
``meta/uaf_episodes.jsonl`` and ``meta/uaf_recording.json``), its integrity check
(:mod:`.integrity`) and synthetic datasets for tests (:mod:`.synthetic`). Never imports the
simulator, so that learning can read datasets without it.
"""
