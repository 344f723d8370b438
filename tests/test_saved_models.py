"""Models saved by an earlier commit load with the settings they were trained with and act as they did (to float round-off)."""

import inspect
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.save_util import load_from_zip_file, save_to_zip_file

from sb3_mvrl import MVRL, MVSAC
from sb3_mvrl.common import defaults, deprecation
from sb3_mvrl.common.policies import MultiViewBasePolicy
from sb3_mvrl.version import __version__

DATA = Path(__file__).resolve().parent / "data"
sys.path.insert(0, str(DATA))
from make_deprecated_models import ACTIONS as DEPRECATED_ACTIONS  # noqa: E402
from make_deprecated_models import MODELS as DEPRECATED_MODELS  # noqa: E402
from make_deprecated_models import path as deprecated_model_path  # noqa: E402
from make_saved_models import act  # noqa: E402

POLICY_DEPRECATED = [option for option, (_, in_policy, _) in DEPRECATED_MODELS.items() if in_policy]


def saved_actions(name: str) -> np.ndarray:
    return np.load(DATA / "saved_models_actions.npz")[name]


@pytest.mark.parametrize("algo", [MVRL, MVSAC])
def test_a_model_saved_with_the_raw_history_input_keeps_it(algo):
    # Saved by tests/data/make_saved_models.py at the class defaults of the time: the GRU read the observations as they
    # were, and the file names no input-scaling setting; whatever the defaults become, the model must load that way
    path = DATA / f"{algo.__name__.lower()}_pendulum_novel.zip"
    data, _, _ = load_from_zip_file(path, load_data=True, device="cpu")
    assert not {"history_unit_scale", "history_scale_bound", "history_scale_fixed"} & set(data["policy_kwargs"])
    model = algo.load(path, device="cpu")
    assert model.policy.history_scale is None and not model.policy.history_unit_scale
    np.testing.assert_allclose(act(model), saved_actions(algo.__name__.lower()), rtol=0, atol=1e-6)


@pytest.mark.parametrize("algo", [MVRL, MVSAC])
def test_a_changed_default_leaves_the_models_saved_before_it_as_they_were(algo, monkeypatch, tmp_path):
    # One more default changed after today's (history_gain, which only initialises weights that the saved ones replace,
    # so the saved file still loads): a model saved before it gets the old value, one saved after it today's
    version = defaults.POLICY_DEFAULTS_VERSION + 1
    monkeypatch.setattr(
        defaults, "POLICY_DEFAULT_CHANGES", (*defaults.POLICY_DEFAULT_CHANGES, (version, {"history_gain": 0.5}))
    )
    monkeypatch.setattr(defaults, "POLICY_DEFAULTS_VERSION", version)
    old = algo.load(DATA / f"{algo.__name__.lower()}_pendulum_novel.zip", device="cpu")
    assert old.policy_defaults_version == 0 and old.policy.history_gain == 0.5
    assert old.policy_kwargs["history_gain"] == 0.5
    np.testing.assert_allclose(act(old), saved_actions(algo.__name__.lower()), rtol=0, atol=1e-6)

    new = algo("MlpMultiViewPolicy", "PendulumNoVel-v1", policy_kwargs=dict(net_arch=[16]), device="cpu")
    assert new.policy_defaults_version == version and new.policy.history_gain == 1.0
    new.save(tmp_path / "new")
    loaded = algo.load(tmp_path / "new", device="cpu")
    assert loaded.policy_defaults_version == version and loaded.policy.history_gain == 1.0
    # Saved again, the old model names the value it was rebuilt with
    old.save(tmp_path / "old")
    again = algo.load(tmp_path / "old", device="cpu")
    assert again.policy.history_gain == 0.5 and again.policy_kwargs["history_gain"] == 0.5


def test_changes_apply_oldest_first(monkeypatch):
    # history_gain changed twice (1.0 -> 0.5 at version 2, 0.5 -> 0.25 at version 3): each version gets its own value
    changes = ((3, {"history_gain": 0.5}), (2, {"history_gain": 1.0, "future_dim": 32}))
    monkeypatch.setattr(defaults, "POLICY_DEFAULT_CHANGES", changes)
    assert defaults.policy_defaults_before(0) == {"history_gain": 1.0, "future_dim": 32}
    assert defaults.policy_defaults_before(2) == {"history_gain": 0.5}
    assert defaults.policy_defaults_before(3) == {}


@pytest.mark.parametrize("algo", [MVRL, MVSAC])
def test_a_model_saved_with_the_running_unit_scale_keeps_it(algo, counting_env_fn, tmp_path):
    # Before the defaults' version 1 a user who passed history_unit_scale=True alone got the running scale with a bound of
    # 1; such a file (written here as that code saved it: no version, only the option the user passed) must load with
    # that scale, its statistics and its actions, not today's fixed scale with a bound of 2. CountingEnv's episode ids and
    # steps are far above 1, so the two scales divide differently and the actions tell them apart
    running = {"history_unit_scale": True, "history_scale_bound": 1.0, "history_scale_fixed": False}
    model = algo(
        "MlpMultiViewPolicy",
        counting_env_fn(),
        learning_starts=64,
        batch_size=32,
        buffer_size=1_000,
        policy_kwargs={"net_arch": [16], "history_hidden_size": 8, **running},
        seed=0,
        device="cpu",
    ).learn(100)
    assert bool((model.policy.history_scale.scale() > 2.0).any())
    model.save(tmp_path / "new")
    data, params, _ = load_from_zip_file(tmp_path / "new", device="cpu")
    assert data["policy_defaults_version"] == defaults.POLICY_DEFAULTS_VERSION >= 1
    del data["policy_defaults_version"]
    data["policy_kwargs"] = {key: value for key, value in data["policy_kwargs"].items() if key not in running}
    data["policy_kwargs"]["history_unit_scale"] = True
    save_to_zip_file(tmp_path / "old", data=data, params=params)

    old = algo.load(tmp_path / "old", device="cpu")
    assert old.policy_defaults_version == 0
    scale = old.policy.history_scale
    assert (scale.bound, scale.fixed) == (old.policy.history_scale_bound, old.policy.history_scale_fixed) == (1.0, False)
    for name in ("mean", "var", "count"):
        assert th.equal(getattr(scale, name), getattr(model.policy.history_scale, name)), name
    np.testing.assert_array_equal(act(old), act(model))
    # Today's bound on the same statistics acts otherwise
    scale.bound = 2.0
    assert not np.array_equal(act(old), act(model))


@pytest.mark.parametrize("saved_before", ["the bound and the mode", "the unit scale"])
def test_a_policy_saved_alone_before_an_option_existed_keeps_what_it_trained_with(saved_before, tmp_path):
    # policy.save() writes every option that exists then; a file from before the bound and the mode existed names
    # history_unit_scale=True alone (the running scale, bound 1), one from before the unit scale names none (raw input)
    running = {"history_unit_scale": True, "history_scale_bound": 1.0, "history_scale_fixed": False}
    settings = running if saved_before == "the bound and the mode" else {"history_unit_scale": False}
    model = MVRL("MlpMultiViewPolicy", "PendulumNoVel-v1", policy_kwargs={"net_arch": [16], **settings}, device="cpu")
    model.policy.save(tmp_path / "policy.pth")
    saved = th.load(tmp_path / "policy.pth", weights_only=False)
    gone = ("history_scale_bound", "history_scale_fixed") if saved_before == "the bound and the mode" else tuple(running)
    saved["data"] = {key: value for key, value in saved["data"].items() if key not in gone}
    th.save(saved, tmp_path / "old.pth")
    loaded = type(model.policy).load(tmp_path / "old.pth", device="cpu")
    assert loaded.history_unit_scale is model.policy.history_unit_scale
    if model.policy.history_unit_scale:
        assert (loaded.history_scale.bound, loaded.history_scale.fixed) == (1.0, False)
    else:
        assert loaded.history_scale is None
    for (name, a), (_, b) in zip(model.policy.state_dict().items(), loaded.state_dict().items(), strict=True):
        assert th.equal(a, b), name


def deprecation_warnings(records: list[warnings.WarningMessage]) -> list[str]:
    return [str(r.message) for r in records if issubclass(r.category, DeprecationWarning) and "sb3_mvrl" in str(r.message)]


def test_the_deprecated_options_go_in_the_next_minor_version():
    major, minor = (int(part) for part in __version__.split(".")[:2])
    assert f"{major}.{minor + 1}.0" == deprecation.REMOVED_IN
    assert set(deprecation.DEPRECATED_OPTIONS) == set(DEPRECATED_MODELS)
    design = (Path(__file__).resolve().parents[1] / "docs" / "design.md").read_text()
    assert f"## {deprecation.VERDICTS}" in design
    # Each warning names a section that exists, and the table has a row per option
    for option, (_, section) in deprecation.DEPRECATED_OPTIONS.items():
        assert f"## {section}" in design, section
        assert f"| `{option}` |" in design, option


@pytest.mark.parametrize("option", list(DEPRECATED_MODELS))
def test_a_deprecated_option_warns_and_a_model_saved_with_it_acts_as_before(option):
    algo, in_policy, value = DEPRECATED_MODELS[option]
    threads = th.get_num_threads()
    th.set_num_threads(1)
    try:
        # Built with it: one warning, at the user's line, that names the measurement and the version that removes it
        kwargs = {"policy_kwargs": {"net_arch": [16], option: value}} if in_policy else {option: value}
        with warnings.catch_warnings(record=True) as records:
            warnings.simplefilter("always")
            algo("MlpMultiViewPolicy", "PendulumNoVel-v1", **kwargs, device="cpu")
        (message,) = deprecation_warnings(records)
        assert message.startswith(f"{option}={value!r} is deprecated and will be removed in sb3_mvrl {deprecation.REMOVED_IN}")
        assert deprecation.DEPRECATED_OPTIONS[option].evidence in message and "docs/design.md" in message
        # It points at the line that passed the option, not into sb3_mvrl or SB3
        assert [r.filename for r in records if str(r.message) == message] == [__file__]
        # Saved with it by the code of before: it loads with it, warns once, and acts bit for bit as it did
        with warnings.catch_warnings(record=True) as records:
            warnings.simplefilter("always")
            model = algo.load(deprecated_model_path(option), device="cpu")
        (message,) = deprecation_warnings(records)
        assert message.startswith(f"{option}={value!r} is deprecated")
        saved = model.policy if in_policy else model
        assert getattr(saved, option) == value
        np.testing.assert_array_equal(act(model), np.load(DEPRECATED_ACTIONS)[option])
    finally:
        th.set_num_threads(threads)
    if option == "exploration_noise":
        np.testing.assert_array_equal(model.action_noise._sigma, value * np.ones(1))
    if option == "batch_size_growth":
        assert model._n_clusterings > 0


@pytest.mark.parametrize("algo", [MVRL, MVSAC])
def test_the_defaults_do_not_warn(algo, tmp_path):
    with warnings.catch_warnings(record=True) as records:
        warnings.simplefilter("always")
        model = algo("MlpMultiViewPolicy", "PendulumNoVel-v1", policy_kwargs={"net_arch": [16]}, device="cpu")
        model.save(tmp_path / "model")
        algo.load(tmp_path / "model", device="cpu")
        # A model saved before the deprecations, at the defaults of then
        algo.load(DATA / f"{algo.__name__.lower()}_pendulum_novel.zip", device="cpu")
        # The deprecated options passed at their defaults
        kwargs = {"exploration_noise": 0.1} if algo is MVRL else {}
        policy_kwargs = {name: inspect.signature(MultiViewBasePolicy).parameters[name].default for name in POLICY_DEPRECATED}
        algo("MlpMultiViewPolicy", "Pendulum-v1", batch_size_growth=False, policy_kwargs=policy_kwargs, **kwargs)
    assert deprecation_warnings(records) == []
