"""The packaging settings that .ci/wheel_smoke relies on (it builds, checks and runs the wheel itself, in CI)."""

import re
from pathlib import Path

import pytest

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10: the backport, in the tests extra
    import tomli as tomllib

ROOT = Path(__file__).resolve().parent.parent


def _pyproject() -> dict:
    with open(ROOT / "pyproject.toml", "rb") as file:
        return tomllib.load(file)


def test_license_is_an_spdx_expression() -> None:
    pyproject = _pyproject()
    # The table form ({text = ...}) makes every build print setuptools' deprecation warning
    assert pyproject["project"]["license"] == "MIT"
    requires = pyproject["build-system"]["requires"]
    setuptools = [r for r in requires if r.startswith("setuptools")]
    assert len(setuptools) == 1
    minimum = re.fullmatch(r"setuptools>=(\d+)(\.\d+)*", setuptools[0])
    assert minimum is not None and int(minimum.group(1)) >= 77, "SPDX license expressions need setuptools 77"


def test_extras_and_setup() -> None:
    extras = _pyproject()["project"]["optional-dependencies"]
    names = {extra: {re.split(r"[<>=\[ ]", requirement)[0] for requirement in extras[extra]} for extra in extras}
    assert {"onnx", "onnxscript", "onnxruntime"} <= names["export"]
    assert {"build", "twine"} <= names["release"]
    # make setup (and so CI) installs them, torch first
    makefile = (ROOT / "Makefile").read_text()
    torch_line = makefile.index("pip install --quiet torch==2.13.0")
    package_line = makefile.index('pip install --quiet -e ".[')
    assert torch_line < package_line
    installed = re.search(r'-e "\.\[([a-z,]+)\]"', makefile[package_line:])
    assert installed is not None and {"tests", "docs", "cluster", "export", "release"} <= set(installed.group(1).split(","))
    assert "make wheel-smoke" in (ROOT / ".ci" / "run").read_text()


def test_wheel_ships_the_hyperparameters() -> None:
    package_data = _pyproject()["tool"]["setuptools"]["package-data"]
    assert package_data["sb3_mvrl.zoo"] == ["hyperparams/*.yml"]
    shipped = {path.name for path in (ROOT / "sb3_mvrl" / "zoo" / "hyperparams").glob("*.yml")}
    assert {"mvrl.yml", "td3.yml", "sac.yml", "td3_history.yml"} <= shipped
    # .ci/wheel_smoke installs torch before the wheel and checks that the wheel holds these files
    smoke = (ROOT / ".ci" / "wheel_smoke").read_text()
    assert smoke.index("torch==2.13.0") < smoke.index('"$wheel[export]"')
    assert "sb3_mvrl/zoo/hyperparams/{mvrl,td3,sac,td3_history}.yml" in smoke


@pytest.fixture(scope="module")
def built(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """
    The sdist and the wheel, as ``python -m build`` makes them (the wheel from the sdist), built from a copy of the
    files the package is made of, so that the build writes nothing into the checkout.
    """
    import shutil
    import subprocess
    import sys

    source = tmp_path_factory.mktemp("source")
    for name in ("pyproject.toml", "README.md", "LICENSE"):
        shutil.copy2(ROOT / name, source / name)
    # sb3_mvrl/zoo/hyperparams is a link to the top-level folder, which the build turns into a copy
    shutil.copytree(ROOT / "hyperparams", source / "hyperparams")
    shutil.copytree(ROOT / "sb3_mvrl", source / "sb3_mvrl", symlinks=True, ignore=shutil.ignore_patterns("__pycache__"))
    dist = source / "dist"
    # No isolation: the installed setuptools (the release extra's build needs no download then)
    subprocess.run(
        [sys.executable, "-m", "build", "--no-isolation", "--outdir", str(dist), str(source)],
        check=True,
        capture_output=True,
    )
    (sdist,) = dist.glob("*.tar.gz")
    (wheel,) = dist.glob("*.whl")
    return {"sdist": sdist, "wheel": wheel}


def test_pyproject_ships_the_licence() -> None:
    project = _pyproject()["project"]
    assert project["license-files"] == ["LICENSE"]
    text = (ROOT / "LICENSE").read_text()
    # The licence that pyproject.toml declares
    assert text.startswith("MIT License\n") and "Permission is hereby granted, free of charge" in text


def test_the_wheel_and_the_sdist_contain_the_licence(built: dict[str, Path]) -> None:
    import tarfile
    import zipfile

    licence = (ROOT / "LICENSE").read_bytes()
    with zipfile.ZipFile(built["wheel"]) as wheel:
        names = wheel.namelist()
        (path,) = [name for name in names if name.endswith(".dist-info/licenses/LICENSE")]
        assert wheel.read(path) == licence
        metadata = wheel.read(next(name for name in names if name.endswith(".dist-info/METADATA"))).decode()
    assert "License-Expression: MIT" in metadata and "License-File: LICENSE" in metadata
    with tarfile.open(built["sdist"]) as sdist:
        members = {member.name.split("/", 1)[1]: member for member in sdist.getmembers() if "/" in member.name}
        assert "LICENSE" in members
        extracted = sdist.extractfile(members["LICENSE"])
        assert extracted is not None and extracted.read() == licence


def test_citation_file_parses_with_the_package_version() -> None:
    import yaml

    import sb3_mvrl

    citation = yaml.safe_load((ROOT / "CITATION.cff").read_text(encoding="utf-8"))
    # The keys that the Citation File Format requires, and the paper as the preferred citation
    assert {"cff-version", "message", "title", "authors"} <= set(citation)
    assert citation["cff-version"] == "1.2.0"
    assert citation["authors"] and all("name" in author or "family-names" in author for author in citation["authors"])
    assert citation["version"] == sb3_mvrl.__version__
    assert citation["license"] == _pyproject()["project"]["license"]
    paper = citation["preferred-citation"]
    assert paper["doi"] == "10.1007/s13042-023-01981-9" and paper["year"] == 2024
    assert [author["family-names"] for author in paper["authors"]] == ["Li", "Zhu", "Wang"]
    assert {"type", "title", "authors"} <= set(paper)
