"""A Sphinx extension that serves MathJax from the local install, so the book's math renders offline.

Jupyter Book loads MathJax from a CDN by default; without internet access the
equations then show as raw ``\\(...\\)``. This extension points Sphinx's
``mathjax_path`` at a copy of MathJax 2.7 that the ``jupyter-server-mathjax``
package (the Jupyter project's own offline MathJax) installs, and copies it
into ``_static/mathjax`` of the built HTML. It lives with the book
(``book/_ext/``) and is listed under ``sphinx.local_extensions`` in ``_config.yml``.
"""

from __future__ import annotations

import shutil
from pathlib import Path

MATHJAX_DIR = "mathjax"
MATHJAX_PATH = f"{MATHJAX_DIR}/MathJax.js?config=TeX-AMS-MML_HTMLorMML-full"


def mathjax_source() -> Path:
    """The folder of the installed MathJax 2.7 (``jupyter_server_mathjax/static``)."""
    import jupyter_server_mathjax

    return Path(jupyter_server_mathjax.__file__).resolve().parent / "static"


def _configure(app, config) -> None:
    config.mathjax_path = MATHJAX_PATH
    config.mathjax3_config = None  # that configuration is for MathJax 3
    config.mathjax2_config = {
        "tex2jax": {
            "inlineMath": [["\\(", "\\)"]],
            "displayMath": [["\\[", "\\]"]],
            "processEscapes": True,
            "processClass": "math|output_area",
            "ignoreClass": "document",
        }
    }


def _copy(app, exception) -> None:
    if exception is None and app.builder.format == "html":
        shutil.copytree(mathjax_source(), Path(app.outdir) / "_static" / MATHJAX_DIR, dirs_exist_ok=True)


def setup(app):
    app.connect("config-inited", _configure)
    app.connect("build-finished", _copy)
    return {"parallel_read_safe": True, "parallel_write_safe": True}
