"""Shared test setup: make ``factories`` importable from every test folder."""

import os
import sys

sys.path.insert(0, os.path.dirname(__file__))
os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
