"""
The figures and statements of README.md and the documentation against their sources: the benchmark report that
``benchmarks/report.py`` writes into docs/benchmarks.md, pyproject.toml, the Makefile and the package's modules.

Each test catches a kind of mistake found in the pages before: the same runs quoted with two intervals, a README
figure that the report does not give, a 3-seed result read as a conclusion, a command that cannot run, a layout table
that places a class in a module it left.
"""

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
DOCS = ROOT / "docs"
README = ROOT / "README.md"
REPORT_BEGIN, REPORT_END = "<!-- report:begin -->", "<!-- report:end -->"
NUMBER = r"-?\d+(?:\.\d+)?"
# ``estimate [low, high]``, as rliable's rows and the prose quote an interval
INTERVAL = re.compile(rf"(?<![\w.])({NUMBER}) \[({NUMBER}), ({NUMBER})\]")
# The pages written by hand that quote the report's figures
PROSE_PAGES = [
    README,
    DOCS / "index.md",
    DOCS / "benchmarks.md",
    DOCS / "changelog.md",
    DOCS / "modules" / "mvrl.md",
    DOCS / "modules" / "mvsac.md",
    DOCS / "guide.md",
    DOCS / "design.md",
]


def report() -> str:
    """:return: the section of docs/benchmarks.md that report.py writes"""
    text = (DOCS / "benchmarks.md").read_text(encoding="utf-8")
    return text.split(REPORT_BEGIN, 1)[1].split(REPORT_END, 1)[0]


# A section between two markers of a documentation page is written by a script (README's markers delimit its own text,
# which the documentation includes)
GENERATED = re.compile(r"<!-- ([\w-]+):begin -->.*?<!-- \1:end -->", flags=re.DOTALL)


def prose(path: Path) -> str:
    """:return: the page without the sections that scripts write (the report, the tuning table, ...)"""
    text = path.read_text(encoding="utf-8")
    return text if path == README else GENERATED.sub("", text)


def generated_figures() -> str:
    """:return: every section of docs/benchmarks.md that a script writes, the report's first"""
    return "\n".join(match.group(0) for match in GENERATED.finditer((DOCS / "benchmarks.md").read_text(encoding="utf-8")))


def readme_part(marker: str) -> str:
    text = README.read_text(encoding="utf-8")
    return text.split(f"<!-- {marker}:begin -->", 1)[1].split(f"<!-- {marker}:end -->", 1)[0]


def decimals(number: str) -> int:
    return len(number.split(".")[1]) if "." in number else 0


def rounds_to(quoted: str, value: str) -> bool:
    """Whether ``quoted`` is ``value`` (a figure of the report) given to ``quoted``'s decimals."""
    return abs(float(quoted) - float(value)) <= 0.5 * 10 ** -decimals(quoted) + 1e-9


def rliable_rows(text: str) -> list[tuple[str, list[tuple[str, str, str]], str]]:
    """
    :param text: the report
    :return: every table row with an interval: its algorithm, its intervals in column order, and the IQM of the
        reference (mvrl) in the same table, which a probability of improvement also depends on
    """
    rows = []
    for table in re.split(r"\n\s*\n", text):
        lines = [line for line in table.splitlines() if line.startswith("| ")]
        reference = ""
        for line in lines:
            cells = [cell.strip() for cell in line.strip("|").split("|")]
            intervals = [match.groups() for cell in cells[1:] for match in INTERVAL.finditer(cell)]
            if not intervals:
                continue
            if cells[0] == "mvrl":
                reference = intervals[0][0]
            rows.append((cells[0], intervals, reference))
    return rows


def test_the_same_runs_have_the_same_interval_in_every_table_of_the_report() -> None:
    # An algorithm's row with the same estimate is the same runs (the oracle's in a task's table, its ablation and its
    # original's no-regret table): its interval, and its probability of improvement over the same MVRL runs, must agree
    seen: dict[tuple, tuple[str, str]] = {}
    rows = rliable_rows(report())
    assert len(rows) > 40, "the report's rliable rows were not found"
    repeated = 0
    for name, intervals, reference in rows:
        for column, (estimate, low, high) in enumerate(intervals):
            # The first interval is the algorithm's own; a later one (P(MVRL > algorithm)) depends on MVRL's runs too
            key = (name, len(intervals), column, intervals[0][0], reference if column else "", estimate)
            if key in seen:
                repeated += 1
                assert seen[key] == (low, high), f"{name}: {estimate} [{low}, {high}] and [{', '.join(seen[key])}]"
            seen[key] = (low, high)
    # The oracle's runs on HalfCheetah-v5 appear three times, on Walker2d-v5 twice, and mvrl's on PendulumNoVel-v1 twice
    assert repeated >= 5


@pytest.mark.parametrize("page", PROSE_PAGES, ids=lambda path: str(path.relative_to(ROOT)))
def test_every_interval_quoted_is_one_the_report_gives(page: Path) -> None:
    # An interval quoted by hand, rounded or not, is one of the report's: after a regeneration moves an interval, the
    # old one left in the prose fails here
    given = [match.groups() for match in INTERVAL.finditer(generated_figures())]
    stale = []
    # An interval broken over two lines is one interval
    for match in INTERVAL.finditer(re.sub(r"\s+", " ", prose(page))):
        quoted = match.groups()
        if not any(all(rounds_to(q, v) for q, v in zip(quoted, value, strict=True)) for value in given):
            stale.append(match.group(0))
    assert not stale, f"{page.name} quotes intervals that the report does not give: {stale}"


def test_readme_figures_are_the_reports() -> None:
    # README gives the report's figures as the report writes them: every mean ± std, interval and decimal figure of
    # its quick start, its choice of algorithm and its results appears in the report verbatim
    text = report()
    tokens = set(re.findall(rf"(?<![\w.]){NUMBER}(?![\w.])", text))
    missing = []
    for marker in ("quick-start", "which", "results"):
        part = readme_part(marker)
        # Not the code's settings, and not the evaluation's or the table's counts
        part = re.sub(r"```.*?```", "", part, flags=re.DOTALL)
        for pair in re.findall(rf"{NUMBER} ± {NUMBER}", part):
            if pair not in text:
                missing.append(pair)
        for match in INTERVAL.finditer(part):
            if match.group(0) not in text:
                missing.append(match.group(0))
        # (the task's description, "zeroed with probability 0.2", is no result)
        for figure in re.findall(r"(?<![\w.\-])(?<!probability )-?\d+\.\d+(?![\w.])", part):
            if figure not in tokens:
                missing.append(figure)
    assert not missing, f"README figures that the report does not give as such: {missing}"
    results = readme_part("results")
    # The results table: the mujoco suite's three tasks, each with MVRL and the oracle
    for task in ("HalfCheetahNoVel-v5", "HopperNoVel-v5", "Walker2dFlicker-v5"):
        assert f"| {task} " in results
    assert "oracle" in results and ("5 seeds" in results or "seeds 1 to 5" in results)


def test_three_seed_results_are_called_indicative() -> None:
    # The protocol asks for five seeds for a claim: where README or the index page cites fewer, it says so
    for path in (README, DOCS / "index.md"):
        for paragraph in re.split(r"\n\s*\n", path.read_text(encoding="utf-8")):
            if re.search(r"seeds 1 to 3|\b(3|three) seeds", paragraph):
                assert "indicative" in paragraph, f"{path.name}: a 3-seed result without 'indicative': {paragraph[:200]}"


STALE = {
    # README's MVSAC paragraph, after all three tasks had five seeds
    r"tasks run so far": "every task of the suites has its runs",
    # docs/modules/mvrl.md: no figure of the page predates benchmarks/run.py
    r"predate the runner": "the figures are the runner's",
    # README's intro: rl_zoo3's own entry points do not know --algo mvrl
    r"RL Zoo all work|\ball work\b": "say which launchers work (docs/zoo.md)",
}


def test_no_stale_phrase() -> None:
    found = [
        f"{path.name}: {pattern!r} ({why})"
        for path in [*PROSE_PAGES, DOCS / "zoo.md", DOCS / "installation.md", DOCS / "quickstart.md"]
        for pattern, why in STALE.items()
        if re.search(pattern, prose(path))
    ]
    assert not found, found


def test_the_running_scale_is_not_described_as_the_default() -> None:
    # "max(1, its running RMS)" is the running scale of before the defaults' version 1; where a paragraph or list item
    # describes it, it names it as that, not as what history_unit_scale does by default (max(1, RMS / 2), fitted once)
    names = ("history_scale_bound=1.0", "running scale", "earlier versions", "bound 1", "before the defaults' version 1")
    for path in PROSE_PAGES:
        for item in re.split(r"\n\s*\n|\n(?=\s*- )", prose(path)):
            if "max(1, its running RMS" in item:
                assert any(name in item for name in names), f"{path.name}: {item[:300]}"


def commands(text: str) -> list[str]:
    """The shell lines of a page's bash blocks and its inline code."""
    blocks = re.findall(r"^```(?:bash|sh|console)\n(.*?)^```", text, flags=re.MULTILINE | re.DOTALL)
    lines = [line.strip() for block in blocks for line in block.splitlines()]
    return [*lines, *re.findall(r"`([^`\n]+)`", text)]


def test_mvrl_runs_only_through_our_launchers() -> None:
    # rl_zoo3's own entry points check --algo before importing --gym-packages: a command that runs mvrl or mvsac with
    # them fails (docs/zoo.md)
    pages = [README, *DOCS.glob("*.md"), *(DOCS / "modules").glob("*.md")]
    wrong = [
        f"{path.name}: {line}"
        for path in pages
        for line in commands(path.read_text(encoding="utf-8"))
        if re.search(r"--algo (mvrl|mvsac)\b", line) and re.match(r"(\S+=\S+ )*(rl_zoo3\b|python -m rl_zoo3)", line)
    ]
    assert not wrong, wrong


def test_readme_versions_are_pyprojects() -> None:
    try:
        import tomllib
    except ModuleNotFoundError:  # Python 3.10: the backport, in the tests extra
        import tomli as tomllib
    with open(ROOT / "pyproject.toml", "rb") as file:
        project = tomllib.load(file)["project"]
    install = readme_part("install")
    assert f"Python {project['requires-python']}" in install
    for requirement in project["dependencies"]:
        name, spec = re.match(r"([A-Za-z0-9_.-]+)(?:\[[^\]]*\])?(.*)", requirement).groups()
        if name in ("stable-baselines3", "sb3-contrib", "rl-zoo3", "gymnasium", "torch"):
            assert f"{name} {spec}" in install, f"README does not give {name} {spec}"
    for extra in project["optional-dependencies"]:
        assert f"`{extra}`" in install, f"README does not name the {extra} extra"


def test_readme_make_commands_are_the_makefiles_and_cis() -> None:
    setup = readme_part("setup")
    makefile = (ROOT / "Makefile").read_text()
    targets = set(re.findall(r"^([a-z][a-z-]*):", makefile, flags=re.MULTILINE))
    named = set(re.findall(r"\bmake ([a-z][a-z-]*)", setup))
    assert {"setup", "test"} <= named and named <= targets, named - targets
    # The two commands of the README's code block are what CI runs
    block = re.search(r"```bash\n(.*?)```", setup, flags=re.DOTALL)
    assert block is not None
    shown = re.findall(r"^make ([a-z-]+)", block.group(1), flags=re.MULTILINE)
    ci = (ROOT / ".ci" / "run").read_text()
    assert shown == ["setup", "test"] and all(f"\nmake {target}\n" in ci for target in shown)


def test_citations_agree() -> None:
    import yaml

    import sb3_mvrl

    citation = yaml.safe_load((ROOT / "CITATION.cff").read_text(encoding="utf-8"))
    for path, text in ((README, readme_part("citing")), (DOCS / "index.md", (DOCS / "index.md").read_text())):
        if path != README:
            # The index page includes README's part, and so its BibTeX
            assert ":start-after: <!-- citing:begin -->" in text
            continue
        assert f"doi     = {{{citation['preferred-citation']['doi']}}}" in text
        assert f"version = {{{sb3_mvrl.__version__}}}" in text
        assert f"pages   = {{{citation['preferred-citation']['start']}--{citation['preferred-citation']['end']}}}" in text


def layout_rows() -> list[tuple[str, list[str]]]:
    """The rows of docs/design.md's layout table: (concept, module paths)."""
    text = (DOCS / "design.md").read_text(encoding="utf-8")
    table = text.split("| concept | module |", 1)[1].split("\n\n", 1)[0]
    rows = []
    for line in table.splitlines()[2:]:
        concept, module = (cell.strip() for cell in line.strip().strip("|").split("|", 1))
        rows.append((concept, re.findall(r"`(sb3_mvrl/[\w/.]*)`", module)))
    return rows


def test_the_layout_table_places_each_class_where_it_is() -> None:
    rows = layout_rows()
    covered = set()
    for concept, paths in rows:
        assert paths, f"no module for {concept}"
        files = []
        for path in paths:
            target = ROOT / path
            assert target.exists(), f"{path} does not exist"
            files += sorted(target.rglob("*.py")) if target.is_dir() else [target]
        covered.update(files)
        source = "\n".join(file.read_text() for file in files)
        # Each class the row names is defined in one of its modules
        for name in re.findall(r"`([A-Z][A-Za-z0-9]+)`", concept):
            assert re.search(rf"^(class {name}\b|{name} = )", source, flags=re.MULTILINE), f"{name} is not in {paths}"
    # Every module of the package is in the table
    modules = {
        path for path in (ROOT / "sb3_mvrl").rglob("*.py") if path.name not in ("__init__.py", "__main__.py", "version.py")
    }
    assert not modules - covered, sorted(str(path.relative_to(ROOT)) for path in modules - covered)
