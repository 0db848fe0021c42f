"""The experiments: the registry of cells (:mod:`.registry`) and the sweep that makes them (:mod:`.sweep`)."""
