"""Sphinx configuration of the pyomo_ancf API reference (``make docs``).

The pages are generated from the docstrings (numpydoc style, read by napoleon);
``make docs`` builds them with ``-W``, so a docstring that Sphinx cannot read
fails the build (and ``tests/test_api_docs.py``).
"""

import os
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))
# importing the package must not touch a display or compile element kernels
os.environ.setdefault("MPLBACKEND", "Agg")

project = "pyomo_ancf"
author = "pyomo_ancf contributors"
copyright = "pyomo_ancf contributors"

from pyomo_ancf import __version__ as release  # noqa: E402

version = release

extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.napoleon",
    "sphinx.ext.mathjax",
    "sphinx.ext.viewcode",
]

# numpydoc sections, read by napoleon
napoleon_google_docstring = False
napoleon_numpy_docstring = True
napoleon_use_rtype = False
napoleon_use_ivar = True
napoleon_preprocess_types = False

autodoc_default_options = {
    "members": True,
    "show-inheritance": True,
    "member-order": "bysource",
}
autodoc_typehints = "none"  # the numpydoc "Parameters" sections carry the types
autoclass_content = "class"
# dataclass fields are described in the class docstring; their repr defaults are noise
autodoc_class_signature = "mixed"

templates_path = []
exclude_patterns = ["_build"]
html_theme = "alabaster"
html_static_path = []
html_theme_options = {"description": "Optimal control of flexible multibody systems", "page_width": "1100px"}
default_role = "code"
