"""The quick start runs as written: its Python blocks, taken from README.md, executed in order with fewer steps."""

import re
from pathlib import Path

import pytest
import torch as th

ROOT = Path(__file__).resolve().parent.parent
README = ROOT / "README.md"
BEGIN, END = "<!-- quick-start:begin -->", "<!-- quick-start:end -->"
# The quick start trains for 20k steps; 300 (100 of them random) exercise the same code in a few seconds
LEARN_CALL = re.compile(r"model\.learn\(\s*[\d_]+")
TEST_STEPS = 300


def quick_start_text() -> str:
    """
    :return: the part of README.md between the quick-start markers, as docs/quickstart.md includes it
    """
    text = README.read_text(encoding="utf-8")
    assert text.count(BEGIN) == 1 and text.count(END) == 1, "README.md needs exactly one pair of quick-start markers"
    return text.split(BEGIN, 1)[1].split(END, 1)[0]


def python_blocks(markdown: str) -> list[str]:
    """
    :param markdown: Markdown text
    :return: the contents of its fenced ```python blocks, in order
    """
    return re.findall(r"^```python\n(.*?)^```", markdown, flags=re.MULTILINE | re.DOTALL)


def test_docs_page_includes_the_readme_quick_start() -> None:
    page = (ROOT / "docs" / "quickstart.md").read_text(encoding="utf-8")
    assert "```{include} ../README.md" in page
    assert f":start-after: {BEGIN}" in page and f":end-before: {END}" in page
    # One copy of the text: the page holds no code of its own
    assert python_blocks(page) == []


def test_quick_start_runs(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    blocks = python_blocks(quick_start_text())
    assert len(blocks) >= 2, "the quick start shows learn/save/load/evaluate and predict with state"
    code, n_subs = LEARN_CALL.subn(f"model.learn({TEST_STEPS}", "\n".join(blocks))
    assert n_subs == 1, f"expected one model.learn(N) call to shorten, found {n_subs}"
    assert "episode_start=" in code and "state=state" in code
    th.set_num_threads(1)
    # Files the quick start saves (mvrl_pendulum.zip) go to the temporary folder
    monkeypatch.chdir(tmp_path)
    namespace: dict = {"__name__": "__quick_start__"}
    exec(compile(code, str(README) + " (quick start)", "exec"), namespace)
    assert (tmp_path / "mvrl_pendulum.zip").exists()
    assert namespace["model"].num_timesteps >= TEST_STEPS
    assert namespace["state"] is not None
