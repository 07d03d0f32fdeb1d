"""eval tests: make the hand-built fake-run helper (eval_fakerun.py, beside this file) importable.

pytest imports test modules without putting their folder on sys.path, so it is added here, once.
"""

from __future__ import annotations

import sys
from pathlib import Path

_HERE = str(Path(__file__).resolve().parent)
if _HERE not in sys.path:
    sys.path.insert(0, _HERE)
