"""Make ``import dbc`` mean the project package, not this test directory.

The project is installed editable through a meta-path finder, so the repository root is not
on ``sys.path``; pytest (rootdir/prepend import mode) puts ``tests/`` there when it imports a
module that sits directly in ``tests/``, and then ``tests/dbc/`` (no ``__init__.py``) is
picked up as a namespace package ``dbc``. A regular package anywhere on ``sys.path`` wins
over namespace portions, so adding the root fixes it. The project-wide fix is
``pythonpath = ["."]`` in the pytest configuration.
"""

from __future__ import annotations

import sys
from pathlib import Path

ROOT = str(Path(__file__).resolve().parents[2])
if ROOT not in sys.path:
    sys.path.append(ROOT)
_pkg = sys.modules.get("dbc")
if _pkg is not None and getattr(_pkg, "__file__", None) is None:  # a namespace stand-in
    for _name in [n for n in sys.modules if n == "dbc" or n.startswith("dbc.")]:
        del sys.modules[_name]
