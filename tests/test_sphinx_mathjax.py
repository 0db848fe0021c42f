"""The book serves MathJax from the local install (sphinx_mathjax), so math renders offline."""

from __future__ import annotations

import sys
from pathlib import Path
from types import SimpleNamespace

import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "book" / "_ext"))

import sphinx_mathjax  # noqa: E402


def test_the_local_mathjax_is_installed():
    src = sphinx_mathjax.mathjax_source()
    assert (src / "MathJax.js").is_file()
    assert (src / "config" / "TeX-AMS-MML_HTMLorMML-full.js").is_file()


def test_the_book_uses_the_extension():
    cfg = yaml.safe_load((ROOT / "_config.yml").read_text())
    assert cfg["sphinx"]["local_extensions"] == {"sphinx_mathjax": "book/_ext"}


def test_the_configuration_named_in_the_path_is_shipped():
    name = sphinx_mathjax.MATHJAX_PATH.split("config=")[1]
    assert (sphinx_mathjax.mathjax_source() / "config" / f"{name}.js").is_file()


def test_configure_points_sphinx_at_the_local_copy():
    config = SimpleNamespace(mathjax_path=None, mathjax3_config={"tex": {}}, mathjax2_config=None)
    sphinx_mathjax._configure(None, config)
    assert config.mathjax_path.startswith("mathjax/MathJax.js?config=")
    assert "://" not in config.mathjax_path
    assert config.mathjax3_config is None and "tex2jax" in config.mathjax2_config


def test_build_finished_copies_mathjax(tmp_path):
    app = SimpleNamespace(builder=SimpleNamespace(format="html"), outdir=str(tmp_path))
    sphinx_mathjax._copy(app, None)
    assert (tmp_path / "_static" / "mathjax" / "MathJax.js").is_file()
