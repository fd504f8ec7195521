"""``make_historic``: the generator of the historic result files in ``tests/data/historic/``, importable.

The generator lives beside the files it wrote (so the folder explains itself); test modules import it from
here (``from historic import make_historic``) instead of each loading it by path.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

_PATH = Path(__file__).resolve().parent / "data" / "historic" / "make_historic.py"
_spec = importlib.util.spec_from_file_location("make_historic", _PATH)
assert _spec is not None and _spec.loader is not None
make_historic = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(make_historic)
