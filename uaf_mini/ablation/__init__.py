"""The Unified Ablation Framework itself: the grammar of configuration names
(:mod:`.naming`: ``A``, ``WA-P``, ``S_LWA-PV_AT_A`` ...) and the pure masking functions that
turn a name into the features a policy sees (:mod:`.masking`). Imports only the master layout.
"""
