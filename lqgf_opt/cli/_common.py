"""Helpers shared by the subcommands."""

from __future__ import annotations

import json
import sys
from typing import Any

from ..model.problem import Problem, load_problem


def add_problem_argument(parser) -> None:
    parser.add_argument("file", metavar="FILE", help="problem file (.json or .toml)")


def read_problem(path: str) -> Problem:
    return load_problem(path)


def print_json(obj: Any) -> None:
    json.dump(obj, sys.stdout, indent=None, allow_nan=False)
    sys.stdout.write("\n")
