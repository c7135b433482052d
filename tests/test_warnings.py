"""The lark-parser DeprecationWarning from the ROS wheels must not fail the suite."""

from __future__ import annotations

import importlib
import sys


def test_lark_import_warning_does_not_fail_the_suite():
    # Import lark afresh under pytest's warning filters (which turn other warnings into errors).
    for name in [m for m in sys.modules if m == "lark" or m.startswith(("lark.", "sre_"))]:
        del sys.modules[name]
    lark = importlib.import_module("lark")
    assert lark.__version__.startswith("0.12"), "the filter in pyproject.toml targets lark 0.12"
