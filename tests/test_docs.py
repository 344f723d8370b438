"""The quick start runs as written: its Python blocks, taken from README.md, executed in order with fewer steps."""

import re
from pathlib import Path

import pytest
import torch as th

ROOT = Path(__file__).resolve().parent.parent
README = ROOT / "README.md"
BEGIN, END = "<!-- quick-start:begin -->", "<!-- quick-start:end -->"
# The quick start trains for 30k steps, 10k of them random; 300, 100 of them random, exercise the same code (200 updates)
# in a few seconds
LEARN_CALL = re.compile(r"model\.learn\(\s*[\d_]+")
LEARNING_STARTS = re.compile(r"learning_starts=[\d_]+")
TEST_STEPS, TEST_LEARNING_STARTS = 300, 100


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
    # The quick start's exploration phase, shortened too, so that the test trains as well as acts
    code, n_subs = LEARNING_STARTS.subn(f"learning_starts={TEST_LEARNING_STARTS}", code)
    assert n_subs <= 1, f"expected at most one learning_starts=N to shorten, found {n_subs}"
    assert "episode_start=" in code and "state=state" in code
    # A task that needs memory: the observation has no velocity
    assert '"PendulumNoVel-v1"' in code and '"Pendulum-v1"' not in code
    th.set_num_threads(1)
    # Files the quick start saves (mvrl_pendulum.zip) go to the temporary folder
    monkeypatch.chdir(tmp_path)
    namespace: dict = {"__name__": "__quick_start__"}
    exec(compile(code, str(README) + " (quick start)", "exec"), namespace)
    assert (tmp_path / "mvrl_pendulum.zip").exists()
    assert namespace["model"].num_timesteps >= TEST_STEPS
    # It trained: gradient steps after the (shortened) exploration, not only random actions
    assert namespace["model"]._n_updates > 0
    assert namespace["state"] is not None


@pytest.mark.parametrize(
    "page, markers",
    [
        ("index.md", ("intro", "which", "results", "citing")),
        ("installation.md", ("install", "setup")),
    ],
)
def test_docs_pages_include_their_readme_parts(page: str, markers: tuple[str, ...]) -> None:
    readme = README.read_text(encoding="utf-8")
    text = (ROOT / "docs" / page).read_text(encoding="utf-8")
    for marker in markers:
        begin, end = f"<!-- {marker}:begin -->", f"<!-- {marker}:end -->"
        # One part of README.md per pair of markers, in order, and the page includes exactly that part
        assert readme.count(begin) == 1 and readme.count(end) == 1 and readme.index(begin) < readme.index(end), marker
        assert f":start-after: {begin}\n:end-before: {end}\n" in text, f"docs/{page} does not include README's {marker}"
