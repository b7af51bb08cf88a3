"""The runnable examples in the detection modules' docstrings."""

from __future__ import annotations

import doctest

import pytest

from rgbt.detect import preprocess, refine
from rgbt.detect.points import find


@pytest.mark.parametrize("module", [preprocess, refine, find], ids=lambda m: m.__name__)
def test_docstring_examples(module):
    res = doctest.testmod(module, optionflags=doctest.ELLIPSIS)
    assert res.failed == 0 and res.attempted > 0
