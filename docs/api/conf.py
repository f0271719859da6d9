"""Sphinx configuration of the torch_acs API reference (autodoc from the docstrings).

Build (from the repository root)::

    .venv/bin/python -m sphinx -b html docs/api docs/api/_build
"""
import os
import sys

sys.path.insert(0, os.path.abspath(os.path.join(os.path.dirname(__file__), "..", "..")))

import torch_acs  # noqa: E402

project = "torch_acs"
author = "torch_acs developers"
copyright = "torch_acs developers"
release = version = torch_acs.__version__

extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.napoleon",  # Google-style "Args:" / "Returns:" sections, as in PyG
    "sphinx.ext.mathjax",
    "sphinx.ext.viewcode",
]

autodoc_member_order = "bysource"
autodoc_default_options = {
    "members": True,          # restricted to a module's __all__ where it has one
    "show-inheritance": True,
}
autodoc_typehints = "description"
# Optional dependencies are imported lazily inside functions; nothing to mock.
napoleon_google_docstring = True
napoleon_numpy_docstring = False
napoleon_custom_sections = [("Shapes", "params_style")]

exclude_patterns = ["_build"]
html_theme = "alabaster"
