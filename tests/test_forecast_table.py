"""One forecast-model table (lqgf_opt.model.forecast.FORECAST_MODELS) for the parser, to_dict and the docs."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from lqgf_opt import Forecast, LQGSystem, Problem, ProblemFileError, parse_problem
from lqgf_opt.model.forecast import FORECAST_MODELS

README = Path(__file__).resolve().parent.parent / "README.md"


def _readme_rows() -> dict[str, tuple[list[str], list[str]]]:
    rows = {}
    for line in README.read_text().splitlines():
        m = re.match(r"^\| `(\w+)` \| (.*) \|$", line)
        if m and m.group(1) in {"window", "preview", "none", "explicit"} | set(FORECAST_MODELS):
            req, _, opt = m.group(2).partition("optional")
            # a key is a code span at the start of a comma/"and"-separated item
            key = r"(?:^|, |and )`(\w+)`"
            rows[m.group(1)] = (re.findall(key, req.strip()), re.findall(key, opt.strip()))
    return rows


def test_readme_lists_the_table():
    rows = _readme_rows()
    assert list(rows) == list(FORECAST_MODELS)
    for name, spec in FORECAST_MODELS.items():
        req, opt = rows[name]
        assert req == list(spec.required), name
        assert opt == list(spec.optional), name


@pytest.mark.parametrize("forecast", [
    Forecast.window([[1.0]], horizon=6, H=2, gamma=0.5, alpha=0.8, convention="lookahead"),
    Forecast.preview([[1.0]], horizon=6, H=3),
    Forecast.none([[2.0]], horizon=6),
    Forecast.explicit([[0.5]], [(3, 1, [[0.25]])], horizon=6),
], ids=lambda f: f.model)
def test_to_dict_writes_the_table_keys_and_round_trips(forecast):
    d = forecast.to_dict()
    spec = FORECAST_MODELS[d["model"]]
    assert set(d) - {"model"} <= set(spec.keys) and set(spec.required) <= set(d)
    prob = Problem(LQGSystem.create(1, 1, 1, 1, 1, 1, 1, horizon=6), forecast)
    again = parse_problem(prob.to_dict()).forecast
    assert again.model == forecast.model and again.K == forecast.K
    assert again.to_dict() == d


def test_the_parser_reads_the_table():
    base = {"horizon": 3, "system": {k: 1 for k in "ABCQRXV"}}
    with pytest.raises(ProblemFileError, match=r"forecast.model: must be one of \['explicit', 'none', "
                                                r"'preview', 'window'\]"):
        parse_problem({**base, "forecast": {"model": "oracle", "W": 1}})
    with pytest.raises(ProblemFileError, match=r"missing required key\(s\) \['alpha'\]"):
        parse_problem({**base, "forecast": {"model": "window", "W": 1, "H": 1, "gamma": 0.5}})
