"""The README's layout table names every folder and top-level module, and nothing that is not there."""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def _table_paths(text: str) -> list[str]:
    section = text.split("## Layout", 1)[1].split("\n## ", 1)[0]
    paths = []
    for line in section.splitlines():
        m = re.match(r"^\| `([^`]+)`", line)
        if m:
            paths.append(m.group(1))
    return paths


def _inner_names(text: str, row: str) -> set[str]:
    """Code spans naming files or folders (``x.py``, ``x/``) in the contents cell of a row."""
    section = text.split("## Layout", 1)[1].split("\n## ", 1)[0]
    names = set()
    for line in section.splitlines():
        if line.startswith(f"| `{row}`"):
            names |= set(re.findall(r"`(\w+(?:\.py|/))`", line.split("|")[2]))
    return names


def _children(pkg: Path) -> set[str]:
    out = set()
    for p in pkg.iterdir():
        if p.is_dir() and (p / "__init__.py").exists():
            out.add(p.name + "/")
        elif p.suffix == ".py" and p.name != "__init__.py":
            out.add(p.name)
    return out


def _repository_folders(root: Path) -> set[str]:
    """Top-level folders holding tracked files (git), else every non-hidden folder but build output."""
    try:
        out = subprocess.run(["git", "-C", str(root), "ls-files"], capture_output=True, text=True,
                             timeout=60, check=True).stdout.split()
    except (OSError, subprocess.SubprocessError):
        out = []
    if out:
        return {f.split("/")[0] + "/" for f in out if "/" in f and not f.startswith(".")}
    return {p.name + "/" for p in root.iterdir() if p.is_dir() and not p.name.startswith(".")
            and not p.name.endswith(".egg-info") and p.name != "build"}


def check(text: str, root: Path) -> list[str]:
    problems = []
    listed = _table_paths(text)
    for path in listed:
        if not (root / path).exists():
            problems.append(f"listed but missing: {path}")
    pkg = root / "lqgf_opt"
    for child in sorted(_children(pkg)):
        if f"lqgf_opt/{child}" not in listed:
            problems.append(f"not listed: lqgf_opt/{child}")
    # only folders of the repository: `pip install -e .` (what CI runs) writes lqgf_opt.egg-info/,
    # and a user's `lqgf reproduce --out reproduction` or `pip wheel .` leave folders that are not layout
    for top in sorted(_repository_folders(root)):
        if top != "lqgf_opt/" and top not in listed:
            problems.append(f"not listed: {top}")
    # a row that names its modules names all of them
    for path in listed:
        named = _inner_names(text, path)
        if path.startswith("lqgf_opt/") and path.endswith("/") and named and (root / path).is_dir():
            have = _children(root / path)
            for name in sorted(named - have):
                problems.append(f"{path}: names {name}, which is not there")
            if path != "lqgf_opt/closed_form/":   # split over two rows (finite, stationary)
                for name in sorted(have - named - {"_validate.py", "_recursion.py"}):
                    problems.append(f"{path}: {name} is not named")
    return problems


def test_readme_layout_table_matches_the_folders():
    assert check((ROOT / "README.md").read_text(), ROOT) == []


def test_the_layout_check_can_fail(tmp_path):
    (tmp_path / "lqgf_opt" / "simulation" / "policies").mkdir(parents=True)
    for f in ("lqgf_opt/__init__.py", "lqgf_opt/simulation/__init__.py",
              "lqgf_opt/simulation/policies/__init__.py", "lqgf_opt/simulation/extra.py", "lqgf_opt/new.py"):
        (tmp_path / f).write_text("")
    (tmp_path / "docs").mkdir()
    text = ("## Layout\n\n| folder | contents |\n|---|---|\n"
            "| `lqgf_opt/simulation/` | `policies/`, `montecarlo/` |\n| `lqgf_opt/gone/` | x |\n\n## Next\n")
    assert check(text, tmp_path) == [
        "listed but missing: lqgf_opt/gone/",
        "not listed: lqgf_opt/new.py",
        "not listed: docs/",
        "lqgf_opt/simulation/: names montecarlo/, which is not there",
        "lqgf_opt/simulation/: extra.py is not named",
    ]
