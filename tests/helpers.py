"""Helpers shared by several test files (a test file never imports another test file).

Import as ``from helpers import ...`` (pytest puts tests/ on sys.path through tests/conftest.py).
"""

from __future__ import annotations
