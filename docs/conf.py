"""Sphinx configuration of the sb3-mvrl documentation (``make docs`` builds it into ``docs/_build/html``)."""

import inspect
import os
import subprocess
import sys
from pathlib import Path

DOCS = Path(__file__).resolve().parent
# The checkout being documented, ahead of any installed copy of the package
sys.path.insert(0, str(DOCS.parent))

import torch  # noqa: E402

import sb3_mvrl  # noqa: E402

project = "sb3-mvrl"
author = "sb3-mvrl contributors"
copyright = "sb3-mvrl contributors"
release = sb3_mvrl.__version__
version = release

extensions = [
    "myst_parser",
    "sphinx.ext.autodoc",
    "sphinx.ext.viewcode",
]
source_suffix = {".rst": "restructuredtext", ".md": "markdown"}
exclude_patterns = ["_build", "_generated", "_scripts", "Thumbs.db", ".DS_Store"]

# The page anchors GitHub makes for headings, so that links like envs.md#variants resolve too
myst_heading_anchors = 3
myst_enable_extensions = ["colon_fence"]

autodoc_member_order = "bysource"
autodoc_typehints = "signature"
autodoc_default_options = {"show-inheritance": True}

html_theme = "sphinx_rtd_theme"
html_title = f"sb3-mvrl {release}"
html_static_path: list[str] = []
html_show_sourcelink = False


def _skip_torch_inherited(app: object, what: str, name: str, obj: object, skip: bool, options: object) -> bool | None:
    """
    Leave out overrides of ``torch.nn.Module`` methods that have no docstring of their own.

    Autodoc would show torch's generic text for them ("Define the computation performed at every call"), while
    overrides of SB3 methods keep SB3's docstring, which describes them.

    :param app: the Sphinx application
    :param what: the kind of the parent object
    :param name: the member's name
    :param obj: the member
    :param skip: whether autodoc skips it already
    :param options: the directive's options
    :return: True to skip the member, None to let autodoc decide
    """
    if inspect.isfunction(obj) and obj.__doc__ is None and name in vars(torch.nn.Module):
        return True
    return None


def setup(app: object) -> None:
    """
    Connect the autodoc hook.

    :param app: the Sphinx application
    """
    app.connect("autodoc-skip-member", _skip_torch_inherited)  # type: ignore[attr-defined]


def _build_diagram() -> None:
    # The diagram is drawn from its script at every build: only the script is kept in the repository
    script = DOCS / "_scripts" / "mvrl_diagram.py"
    target = DOCS / "_generated" / "mvrl_diagram.png"
    if target.exists() and target.stat().st_mtime >= script.stat().st_mtime:
        return
    target.parent.mkdir(exist_ok=True)
    env = {**os.environ, "MPLBACKEND": "Agg"}
    subprocess.run([sys.executable, str(script), str(target)], check=True, env=env)


_build_diagram()
