"""Where the jobs put their run folders by default: ``ROOT/runs/...``.

``ROOT`` is the checkout the package runs from (the parent of ``eventvla_jax/``, with the editable
install), or the working directory when the package is installed outside a checkout.
"""
from __future__ import annotations

import os


def repo_root() -> str:
    here = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    return here if os.path.exists(os.path.join(here, "pyproject.toml")) else os.getcwd()


ROOT = repo_root()
