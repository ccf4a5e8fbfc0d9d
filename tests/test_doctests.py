"""Run the docstring examples, so that defaults cannot drift from the text."""

from __future__ import annotations

import doctest
import importlib

import pytest

MODULES = [
    "panelrectify.pattern",
    "panelrectify.mapping.homography",
    "panelrectify.calibration",
    "panelrectify.simulate",
    "panelrectify.simulate.geometry",
    "panelrectify.simulate.render",
    "panelrectify.simulate.defects",
    "panelrectify.detect",
    "panelrectify.grid",
    "panelrectify.printed",
    "panelrectify.residuals",
    "panelrectify.report.adapter",
    "panelrectify.report.measurement",
]


@pytest.mark.parametrize("name", MODULES)
def test_docstring_examples(name):
    mod = importlib.import_module(name)
    res = doctest.testmod(mod, optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    assert res.failed == 0, f"{res.failed} docstring example(s) failed in {name}"
