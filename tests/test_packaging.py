"""The packaging settings that .ci/wheel_smoke relies on (it builds, checks and runs the wheel itself, in CI)."""

import re
from pathlib import Path

import pytest

# Python 3.11's standard library
tomllib = pytest.importorskip("tomllib")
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
