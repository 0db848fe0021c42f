"""Small helpers every layer may use: atomic files and one-line load errors (:mod:`.files`),
CLI argument types (:mod:`.arguments`) and the manifest a result carries (:mod:`.manifest`).
Nothing here imports the rest of the package.
"""
