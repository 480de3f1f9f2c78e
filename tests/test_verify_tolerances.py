"""The tolerance table of lqgf verify is the documented one (docs/theory.md, section 10)."""

from __future__ import annotations

import re

from conftest import ROOT
from lqgf_opt.verify import TOLERANCES
from lqgf_opt.verify.tolerances import TOLERANCE_MEANING


def _documented() -> dict[str, float]:
    text = (ROOT / "docs" / "theory.md").read_text()
    block = text.split("<!-- tolerance table: pinned to TOLERANCES by tests/test_verify_tolerances.py -->", 1)[1]
    rows = {}
    for line in block.splitlines()[3:]:
        if not line.startswith("|"):
            break
        m = re.match(r"\|\s*`([^`]+)`\s*\|\s*`([^`]+)`\s*\|", line)
        assert m, line
        rows[m.group(1)] = float(m.group(2))
    return rows


def test_tolerance_table_is_the_documented_one():
    assert _documented() == TOLERANCES


def test_every_tolerance_is_explained():
    assert set(TOLERANCE_MEANING) == set(TOLERANCES)


def test_every_tolerance_is_used_by_a_check():
    import inspect

    from lqgf_opt.verify import crosscheck

    src = inspect.getsource(crosscheck)
    for name in TOLERANCES:
        assert f'tol["{name}"]' in src, name
