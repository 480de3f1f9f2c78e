"""Documentation that runs (issue 8, item 6): README.md's Python blocks and the examples."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
BLOCK = re.compile(r"^```python\n(.*?)^```", re.S | re.M)


def readme_blocks() -> list[str]:
    return BLOCK.findall((ROOT / "README.md").read_text())


def test_readme_python_blocks_run_in_order(monkeypatch, capsys, tmp_path):
    blocks = readme_blocks()
    assert len(blocks) >= 3, "README.md lost its Python examples"
    # the blocks use paths relative to the repository root; run them in a scratch folder
    # that sees the repository's examples, so what they write does not land in the checkout
    (tmp_path / "examples").symlink_to(ROOT / "examples")
    monkeypatch.chdir(tmp_path)
    namespace: dict = {"__name__": "__readme__"}
    for k, code in enumerate(blocks):
        exec(compile(code, f"README.md python block {k + 1}", "exec"), namespace)
    # the online loop ran to the end of the horizon with the tracker feeding the controller
    assert namespace["ctrl"].t == namespace["system"].T
    assert namespace["tracker"].tau == namespace["system"].T
    assert namespace["cost"] > 0


def test_readme_block_extraction_sees_every_python_fence():
    text = (ROOT / "README.md").read_text()
    assert len(readme_blocks()) == text.count("```python\n")


def _run_example(name: str) -> str:
    env = dict(os.environ, PYTHONPATH=str(ROOT))  # the checkout's package, not an installed one
    proc = subprocess.run([sys.executable, str(ROOT / "examples" / name)], capture_output=True, text=True,
                          timeout=300, env=env, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr
    assert "Traceback" not in proc.stderr and "Warning" not in proc.stderr, proc.stderr
    return proc.stdout


def test_online_revisions_example_matches_J_star():
    out = _run_example("online_revisions.py")
    z = float(re.search(r"z = ([-+]\d+\.\d+) standard errors", out).group(1))
    # 4000 runs, fixed seed: the mean cost is within 4 standard errors of J*
    assert abs(z) < 4.0, out


@pytest.mark.parametrize("name", ["scalar_example.py", "robot_example.py"])
def test_tutorial_examples_run(name):
    assert _run_example(name).strip()
