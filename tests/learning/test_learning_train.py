"""Training, bundles and the one-step policy."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
import torch
from test_learning_synthetic import wall_following

from scoutd.learning.bundle import BundleError, load_bundle, save_bundle, write_bundle
from scoutd.learning.dataset import DemoArrays
from scoutd.learning.errors import LearningError, PolicyError
from scoutd.learning.model import Policy
from scoutd.learning.monitor import calibrate_monitor
from scoutd.learning.selection import select
from scoutd.learning.train import base_share_weights, rescale_weights, split_by_episode, train

FAST = {"epochs": 5, "progress": False}


@pytest.fixture(scope="module")
def demo_and_selection():
    demo = wall_following(episodes=3, steps=500)
    return demo, select(demo)


@pytest.fixture(scope="module")
def trained(demo_and_selection):
    demo, result = demo_and_selection
    return train(demo, result, seeds=[0, 1], **FAST)


def _weights(net):
    return [p.detach().clone() for p in net.parameters()]


def test_same_seed_gives_identical_weights(demo_and_selection):
    demo, result = demo_and_selection
    a = train(demo, result, seeds=[3], **FAST)
    b = train(demo, result, seeds=[3], **FAST)
    c = train(demo, result, seeds=[4], **FAST)
    assert all(torch.equal(x, y) for x, y in zip(_weights(a.best), _weights(b.best), strict=True))
    assert not all(torch.equal(x, y) for x, y in zip(_weights(a.best), _weights(c.best), strict=True))


def test_default_network_is_9_6_2_with_one_key_sensor(demo_and_selection):
    demo, _ = demo_and_selection
    result = select(demo, view="raw", key_mode="count", key_count=1)
    out = train(demo, result, seeds=[0], epochs=1, progress=False)
    assert out.layer_sizes == [9, 6, 2]
    assert out.inputs.names[-1] == "key:sonar_4"


def test_training_reduces_the_loss_and_reports_every_seed(demo_and_selection):
    demo, result = demo_and_selection
    out = train(demo, result, seeds=[0, 1], epochs=30, progress=False)
    summary = out.summary()
    assert [s["seed"] for s in summary["seeds"]] == [0, 1]
    assert all(s["val_loss"] < 1.0 for s in summary["seeds"])  # better than predicting the mean
    assert summary["best_seed"] in (0, 1) and summary["selection"] == "auto"


def test_selection_modes_choose_different_training_steps(demo_and_selection):
    demo, result = demo_and_selection
    auto = train(demo, result, selection="auto", seeds=[0], epochs=1, progress=False)
    none = train(demo, result, selection="none", seeds=[0], epochs=1, progress=False)
    truth = train(demo, result, selection="truth", seeds=[0], epochs=1, progress=False)
    assert none.train_mask.sum() > auto.train_mask.sum()
    assert not np.any(truth.train_mask & demo.label)
    with pytest.raises(LearningError, match="needs ground-truth labels"):
        train(replace(demo, label=None), result, selection="truth", seeds=[0], epochs=1, progress=False)
    with pytest.raises(LearningError, match="unknown selection"):
        train(demo, result, selection="magic", seeds=[0], epochs=1, progress=False)


def test_selection_from_other_data_is_refused(demo_and_selection):
    demo, result = demo_and_selection
    other = wall_following(episodes=1, seed=9)
    with pytest.raises(LearningError, match="other data"):
        train(other, result, seeds=[0], epochs=1, progress=False)


def test_validation_holds_out_whole_episodes_or_a_tail_block(demo_and_selection):
    demo, _ = demo_and_selection
    val, _ = split_by_episode(demo, 0.2)
    assert set(np.unique(demo.episode[val])) == {2}
    single = wall_following(episodes=1, steps=500)
    val, how = split_by_episode(single, 0.2)
    assert val.sum() == 100 and val[-100:].all() and "single episode" in how


def test_a_validation_fraction_of_zero_holds_nothing_out_and_every_usable_step_trains(demo_and_selection):
    demo, result = demo_and_selection
    val, how = split_by_episode(demo, 0.0)
    assert not val.any() and how == "nothing held out"
    with pytest.raises(LearningError, match=r"validation fraction must be in \[0, 1\), got 1.0"):
        split_by_episode(demo, 1.0)
    trained = train(demo, result, seeds=[0, 1], epochs=1, progress=False, val_fraction=0.0)
    assert not trained.val_mask.any() and trained.train_mask.sum() == result.keep.sum()
    # no validation loss to rank the seeds by: the training loss does
    assert all(np.isnan(e["val_loss"]) for e in trained.per_seed)
    losses = [e["train_loss"] for e in trained.per_seed]
    assert trained.best_index == int(np.argmin(losses))


def test_validation_parts_are_each_held_out_on_their_own(demo_and_selection):
    """Base demonstrations followed by appended ones: without parts the last episodes (the
    appended) alone validate; with the part boundary the last of each part does."""
    from scoutd.learning.dataset import DemoArrays

    demo, _ = demo_and_selection
    appended = DemoArrays.concatenate([demo, wall_following(episodes=2, steps=100, seed=5)])
    boundary = demo.steps
    together, _ = split_by_episode(appended, 0.2)
    assert not together[:boundary].any()  # 5 episodes: the two appended ones held out
    apart, how = split_by_episode(appended, 0.2, (boundary,))
    assert set(np.unique(appended.episode[apart])) == {2, 4}
    assert apart[:boundary].any() and apart[boundary:].any() and "episodes [2] held out of 3" in how
    # one episode after the boundary: its tail block is held out, as for a single episode
    one = DemoArrays.concatenate([demo, wall_following(episodes=1, steps=100, seed=5)])
    val, how = split_by_episode(one, 0.2, (boundary,))
    assert val[boundary:].sum() == 20 and val[-20:].all() and "single episode" in how
    for bad in ((0,), (appended.steps,), (boundary + 1,)):
        with pytest.raises(LearningError, match="validation part"):
            split_by_episode(appended, 0.2, bad)


def test_base_share_weights_give_the_base_steps_their_share_as_a_group():
    base = np.array([True] * 20 + [False] * 80)  # the base outnumbered 4 to 1
    for share in (0.5, 0.3, 0.9):
        w = base_share_weights(base, share)
        assert w.sum() == pytest.approx(base.size)  # mean weight 1: the loss keeps its scale
        assert w[base].sum() / w.sum() == pytest.approx(share)
        assert np.unique(w[base]).size == np.unique(w[~base]).size == 1  # equal within a group
    # a base that already weighs that much by its count, or a group that is empty: no weights
    assert base_share_weights(base, 0.2) is None and base_share_weights(base, 0.1) is None
    assert base_share_weights(np.ones(5, bool), 0.5) is None and base_share_weights(np.zeros(5, bool), 0.5) is None
    for bad in (0.0, 1.0, -0.5, float("nan")):
        with pytest.raises(LearningError, match="share of the loss must be in"):
            base_share_weights(base, bad)


@pytest.fixture(scope="module")
def base_and_appended():
    """Two base episodes followed by four appended ones: the base is a third of the steps."""
    base = wall_following(episodes=2, steps=300)
    demo = DemoArrays.concatenate([base, wall_following(episodes=4, steps=300)])
    return demo, select(demo), base.steps


def _group_mse(net, result, demo, mask, rows):
    x = result.inputs.compute(demo.sonar_in, demo.t, demo.episode)
    norm = result.normalisation
    x = torch.from_numpy((x[mask & rows] - norm["input_mean"]) / norm["input_std"])
    y = torch.from_numpy((demo.cmd[mask & rows] - norm["output_mean"]) / norm["output_std"])
    with torch.no_grad():
        return float(((net(x) - y) ** 2).mean())


def test_with_a_base_share_the_loss_weighs_each_group_as_set(base_and_appended):
    demo, selection, base_steps = base_and_appended
    parts = {"val_parts": (base_steps,), "seeds": [0], **FAST}
    plain = train(demo, selection, **parts)
    weighted = train(demo, selection, base_steps=base_steps, base_share=0.5, **parts)
    is_base = np.arange(demo.steps) < base_steps
    summary = weighted.summary()
    assert summary["loss_weighted"] and summary["base_share"] == 0.5
    assert summary["base_train_steps"] == int((weighted.train_mask & is_base).sum()) < weighted.train_mask.sum() / 2
    # the training loss reported is the two groups' mean errors, half each; the validation loss
    # the same on its own counts (at least half: a base already half of it keeps its count)
    for mask, key in ((weighted.train_mask, "train_loss"), (weighted.val_mask, "val_loss")):
        share = max(0.5, float(is_base[mask].mean()))
        base_mse = _group_mse(weighted.best, weighted, demo, mask, is_base)
        appended_mse = _group_mse(weighted.best, weighted, demo, mask, ~is_base)
        assert weighted.per_seed[0][key] == pytest.approx(share * base_mse + (1 - share) * appended_mse, rel=1e-9)
    assert float(is_base[weighted.train_mask].mean()) < 0.4  # so the training loss was weighted
    assert not all(torch.equal(a, b) for a, b in zip(_weights(plain.best), _weights(weighted.best), strict=True))
    # a share the base already has by its count changes nothing: the same network, bit for bit
    loose = train(demo, selection, base_steps=base_steps, base_share=0.2, **parts)
    assert not loose.summary()["loss_weighted"] and loose.per_seed[0]["train_loss"] == plain.per_seed[0]["train_loss"]
    assert all(torch.equal(a, b) for a, b in zip(_weights(plain.best), _weights(loose.best), strict=True))
    with pytest.raises(LearningError, match="needs them followed by appended steps"):
        train(demo, selection, base_steps=demo.steps, base_share=0.5, **parts)


def test_progress_bar_is_one_updating_line(demo_and_selection, capsys):
    demo, result = demo_and_selection
    train(demo, result, seeds=[0], epochs=3, progress=True)
    err = capsys.readouterr().err
    assert err.count("\r") == 3 and err.endswith("\n") and err.count("\n") == 1
    assert "epoch 3/3" in err and "loss" in err


def test_bundle_round_trip_and_numpy_equals_torch(trained, demo_and_selection, tmp_path):
    demo, result = demo_and_selection
    calibration = calibrate_monitor(result, demo=demo)
    path = save_bundle(tmp_path / "wall.policy", trained, result, calibration)
    assert [p.name for p in tmp_path.iterdir()] == ["wall.policy"]
    bundle = load_bundle(path)
    assert bundle["layer_sizes"] == trained.layer_sizes and bundle["activation"] == "tanh"
    assert bundle["input_names"] == trained.inputs.names
    assert bundle["training"]["data_sha256"] == trained.data_sha256
    assert bundle["monitor"]["threshold"] == pytest.approx(calibration["threshold"])
    assert isinstance(bundle["software_version"], str) and bundle["software_version"]
    policy = Policy.from_bundle(bundle)
    inputs = trained.inputs.compute(demo.sonar_in, demo.t, demo.episode)[:200]
    np.testing.assert_allclose(policy.forward_numpy(inputs), policy.forward_torch(inputs), atol=1e-6)
    with torch.no_grad():
        norm = trained.normalisation
        expected = trained.best(torch.from_numpy((inputs - norm["input_mean"]) / norm["input_std"])).numpy()
    np.testing.assert_allclose(
        policy.forward_numpy(inputs), expected * norm["output_std"] + norm["output_mean"], atol=1e-6
    )
    step = policy.step(demo.sonar_in[0], demo.t[0])
    np.testing.assert_allclose(step, policy.forward_numpy(inputs[:1])[0], atol=1e-9)


def test_training_can_start_from_a_bundle_exactly_where_it_drove(trained, demo_and_selection, tmp_path):
    demo, result = demo_and_selection
    start = load_bundle(
        save_bundle(tmp_path / "start.safetensors", trained, result, calibrate_monitor(result, demo=demo))
    )
    inputs = trained.inputs.compute(demo.sonar_in, demo.t, demo.episode)[:300]
    before = Policy.from_bundle(start).forward_numpy(inputs)
    # another hold-out, so this training's own scaling would differ from the bundle's; at lr 0
    # nothing moves, so each seed's network must drive exactly as the bundle did
    held = train(demo, result, seeds=[5, 6], epochs=1, lr=0.0, val_fraction=0.5, start_from=start, progress=False)
    own = train(demo, result, seeds=[5], epochs=1, lr=0.0, val_fraction=0.5, progress=False)
    assert not np.allclose(own.normalisation["input_mean"], start["normalisation"]["input_mean"])
    for key, value in own.normalisation.items():  # it scales by its own set, the bundle's weights re-expressed
        np.testing.assert_array_equal(held.normalisation[key], value)
    for k in range(2):
        again = load_bundle(save_bundle(tmp_path / f"k{k}.safetensors", held, result, None, network_index=k))
        np.testing.assert_allclose(Policy.from_bundle(again).forward_numpy(inputs), before, atol=1e-5)
    assert held.settings["started_from"] == {"data_sha256": start["training"]["data_sha256"], "seed": 0}
    afresh = load_bundle(save_bundle(tmp_path / "afresh.safetensors", own, result, None))
    assert not np.allclose(Policy.from_bundle(afresh).forward_numpy(inputs), before, atol=1e-2)
    assert "started_from" not in own.settings


def test_rescaled_weights_compute_the_same_commands_from_the_same_readings():
    rng = np.random.default_rng(3)
    sizes = [4, 6, 5, 2]
    weights = [
        {"weight": rng.normal(size=(n_out, n_in)), "bias": rng.normal(size=n_out)}
        for n_in, n_out in zip(sizes[:-1], sizes[1:], strict=True)
    ]
    old = {
        "input_mean": rng.normal(30, 5, 4),
        "input_std": rng.uniform(1, 9, 4),
        "output_mean": np.array([100.0, 90.0]),
        "output_std": np.array([20.0, 35.0]),
    }
    new = {
        "input_mean": rng.normal(60, 5, 4),
        "input_std": rng.uniform(1, 40, 4),
        "output_mean": np.array([80.0, 110.0]),
        "output_std": np.array([50.0, 12.0]),
    }

    def commands(layers, scaling, readings):
        h = (readings - scaling["input_mean"]) / scaling["input_std"]
        for i, (w, b) in enumerate(layers):
            h = h @ np.asarray(w).T + b
            h = np.tanh(h) if i < len(layers) - 1 else h
        return h * scaling["output_std"] + scaling["output_mean"]

    readings = rng.uniform(6, 255, (50, 4))
    given = [(layer["weight"], layer["bias"]) for layer in weights]
    moved = rescale_weights(weights, old, new)
    np.testing.assert_allclose(commands(moved, new, readings), commands(given, old, readings), rtol=1e-9, atol=1e-9)
    for (w, b), (w0, b0) in list(zip(moved, given, strict=True))[1:-1]:  # the layers between are untouched
        np.testing.assert_array_equal(w, w0)
        np.testing.assert_array_equal(b, b0)
    assert not np.allclose(moved[0][0], given[0][0]) and not np.allclose(moved[-1][1], given[-1][1])


def test_a_bundle_with_other_inputs_or_layers_cannot_be_started_from(trained, demo_and_selection, tmp_path):
    demo, result = demo_and_selection
    start = load_bundle(save_bundle(tmp_path / "start.safetensors", trained, result, None))
    other_keys = select(demo, view="raw", key_mode="count", key_count=1)
    assert other_keys.key_names != result.key_names
    with pytest.raises(LearningError, match=r"the network to start from takes the inputs .*train with its view"):
        train(demo, other_keys, seeds=[0], epochs=1, start_from=start, progress=False)
    with pytest.raises(LearningError, match=r"the network to start from has layers \[\d+, 6, 2\] \(tanh\)"):
        train(demo, result, seeds=[0], epochs=1, hidden=(12,), start_from=start, progress=False)


def test_torn_bundle_is_a_bundle_error_naming_the_file(trained, demo_and_selection, tmp_path):
    _, result = demo_and_selection
    path = save_bundle(tmp_path / "wall.policy", trained, result)
    data = path.read_bytes()
    torn = tmp_path / "torn.policy"
    torn.write_bytes(data[: len(data) // 2])
    with pytest.raises(BundleError, match="torn.policy: the model bundle is torn.*scoutctl train") as caught:
        load_bundle(torn)
    assert "PytorchStreamReader" not in str(caught.value)
    with pytest.raises(BundleError, match="no such bundle"):
        load_bundle(tmp_path / "absent.policy")


#: What torch says of files it cannot load; none of it may reach the user.
TORCH_WORDS = ("weights_only", "Please file an issue", "PytorchStreamReader", "UnpicklingError", "load key")


def test_random_bytes_and_foreign_torch_files_are_named_in_our_words(tmp_path):
    noise = tmp_path / "noise.pt"
    noise.write_bytes(np.random.default_rng(1).bytes(4096))
    foreign = tmp_path / "foreign.pt"
    torch.save(torch.nn.Linear(2, 2), foreign)  # a whole module: not plain data
    empty = tmp_path / "empty.pt"
    empty.write_bytes(b"")
    for path, words in (
        (noise, "not a model bundle"),
        (foreign, "a PyTorch file, but not a superscout model bundle"),
        (empty, "the file is empty"),
    ):
        with pytest.raises(BundleError) as caught:
            load_bundle(path)
        message = str(caught.value)
        assert message.startswith(f"{path}: {words}") and "scoutctl train" in message, message
        assert not any(w in message for w in TORCH_WORDS), message


def test_mismatched_bundle_is_a_bundle_error(trained, demo_and_selection, tmp_path):
    _, result = demo_and_selection
    path = save_bundle(tmp_path / "wall.policy", trained, result)
    bundle = load_bundle(path)
    bundle["layer_sizes"] = [9, 7, 2]
    write_bundle(tmp_path / "bad.policy", bundle)
    with pytest.raises(BundleError, match="bad.policy.*layer 0 weights"):
        load_bundle(tmp_path / "bad.policy")
    bundle = load_bundle(path)
    bundle["key_sensor_names"] = [*bundle["key_sensor_names"], "sonar_99"]
    write_bundle(tmp_path / "names.policy", bundle)
    with pytest.raises(BundleError, match="names.policy: key sensor names and indices differ"):
        load_bundle(tmp_path / "names.policy")
    write_bundle(tmp_path / "foreign.policy", {"format": "other", "weights": [], "normalisation": {}})
    with pytest.raises(BundleError, match="not a superscout policy bundle"):
        load_bundle(tmp_path / "foreign.policy")


def test_a_bundle_that_reads_what_the_robot_lacks_or_cannot_scale_is_refused_on_load(
    trained, demo_and_selection, tmp_path
):
    """Found by pushing hand-edited bundles over the fleet: they installed, then failed on the
    first reading. Each is one BundleError on load, naming the file and the field."""
    _, result = demo_and_selection
    path = save_bundle(tmp_path / "wall.safetensors", trained, result)
    zero_std = load_bundle(path)["normalisation"]["input_std"].copy()
    zero_std[0] = 0.0
    cases = {
        "sonar99": (lambda b: b["base_sonars"].__setitem__(0, 99), "base sonars .* outside 0-15"),
        "key99": (lambda b: b["key_sensor_indices"].__setitem__(0, 99), "key sensor indices .* outside"),
        "keybool": (lambda b: b["key_sensor_indices"].__setitem__(0, True), "key sensor indices"),
        "view": (lambda b: b.__setitem__("input_view", "sideways"), "unknown sensor view 'sideways'"),
        "std0": (
            lambda b: b["normalisation"].__setitem__("input_std", zero_std),
            "input_std must be finite and above 0",
        ),
        "sizes": (lambda b: b.__setitem__("layer_sizes", 5), "fields are of the wrong kind"),
    }
    for name, (edit, message) in cases.items():
        bundle = load_bundle(path)
        edit(bundle)
        write_bundle(tmp_path / f"{name}.safetensors", bundle)
        with pytest.raises(BundleError, match=f"{name}.safetensors: .*{message}"):
            load_bundle(tmp_path / f"{name}.safetensors")
    from safetensors.numpy import load, save

    data = path.read_bytes()
    metadata = json.loads(data[8 : 8 + int.from_bytes(data[:8], "little")])["__metadata__"]
    key, text = next(iter(metadata.items()))
    deep = text.replace('"activation":', '"nested": ' + "[" * 100_000 + "]" * 100_000 + ', "activation":', 1)
    (tmp_path / "deep.safetensors").write_bytes(save(load(data), metadata={key: deep}))
    with pytest.raises(BundleError, match="deep.safetensors: the bundle's metadata is not valid JSON"):
        load_bundle(tmp_path / "deep.safetensors")


def test_nan_in_or_out_of_the_policy_is_a_policy_error(trained, demo_and_selection, tmp_path):
    demo, result = demo_and_selection
    policy = Policy.from_bundle(load_bundle(save_bundle(tmp_path / "p.policy", trained, result)))
    row = demo.sonar_in[0].copy()
    row[2] = np.nan
    with pytest.raises(PolicyError, match="stop the robot"):
        policy.step(row)
    policy.weights[0] = (policy.weights[0][0] * np.nan, policy.weights[0][1])
    with pytest.raises(PolicyError, match="non-finite wheel command"):
        policy.forward_numpy(np.zeros((1, policy.inputs.count)))


def test_bundles_are_safetensors_and_every_kind_of_wrong_file_is_one_bundle_error(
    trained, demo_and_selection, tmp_path
):
    from safetensors.numpy import load, save

    _, result = demo_and_selection
    path = save_bundle(tmp_path / "wall.safetensors", trained, result)
    tensors = load(path.read_bytes())  # a plain safetensors reader sees the weights
    assert tensors["layers.0.weight"].shape == (trained.layer_sizes[1], trained.layer_sizes[0])
    assert load_bundle(path)["file_format"] == "safetensors"
    cases = {
        "random.bin": (bytes(range(256)) * 8, "not a model bundle"),
        "empty.bin": (b"", "the file is empty"),
        "foreign.safetensors": (save({"w": np.zeros(3)}), "not a superscout policy bundle"),
        "torn.safetensors": (path.read_bytes()[:-40], "the model bundle is torn"),
    }
    for name, (data, message) in cases.items():
        (tmp_path / name).write_bytes(data)
        with pytest.raises(BundleError, match=f"{name}: .*{message}") as caught:
            load_bundle(tmp_path / name)
        assert "weights_only" not in str(caught.value) and "file an issue" not in str(caught.value)


def test_an_old_torch_bundle_loads_and_converts(trained, demo_and_selection, tmp_path, capsys):
    from scoutd.cli import main

    _, result = demo_and_selection
    bundle = load_bundle(save_bundle(tmp_path / "wall.safetensors", trained, result))
    old = {k: v for k, v in bundle.items() if k != "file_format"}
    old["weights"] = [{k: torch.from_numpy(v) for k, v in layer.items()} for layer in old["weights"]]
    old["normalisation"] = {k: torch.from_numpy(v) for k, v in old["normalisation"].items()}
    for key in ("input_low", "input_high", "characteristic_vector"):
        old[key] = torch.from_numpy(old[key])
    torch.save(old, tmp_path / "old.pt")
    legacy = load_bundle(tmp_path / "old.pt")
    assert legacy["file_format"] == "torch-legacy"
    np.testing.assert_array_equal(legacy["weights"][0]["weight"], bundle["weights"][0]["weight"])
    assert main(["model", "show", str(tmp_path / "old.pt")]) == 0
    assert "scoutctl model convert" in capsys.readouterr().out
    assert main(["model", "convert", str(tmp_path / "old.pt")]) == 0
    converted = load_bundle(tmp_path / "old.safetensors")
    assert converted["file_format"] == "safetensors"
    np.testing.assert_array_equal(converted["normalisation"]["output_std"], bundle["normalisation"]["output_std"])
    assert main(["model", "convert", str(tmp_path / "old.pt")]) != 0  # the target exists: never replaced
    assert "exists" in capsys.readouterr().err


def test_model_show_prints_what_the_bundle_holds(trained, demo_and_selection, tmp_path, capsys):
    import json

    from scoutd.cli import main

    demo, result = demo_and_selection
    path = save_bundle(tmp_path / "wall.safetensors", trained, result, calibrate_monitor(result, demo=demo))
    assert main(["model", "show", str(path), "--json"]) == 0
    shown = json.loads(capsys.readouterr().out)
    assert shown["layer_sizes"] == trained.layer_sizes and shown["inputs"] == trained.inputs.names
    assert [k["index"] for k in shown["key_sensors"]] == list(trained.inputs.key_indices)
    assert shown["training"]["data_sha256"] == trained.data_sha256 and shown["monitor"]["threshold"] > 0
    assert shown["software_version"] and len(shown["characteristic_vector"]) == len(shown["key_sensors"])
    assert main(["model", "show", str(path)]) == 0
    text = capsys.readouterr().out
    assert "key sensors" in text and trained.data_sha256 in text
    assert main(["model", "show", str(tmp_path / "absent.safetensors")]) != 0
    assert "no such bundle" in capsys.readouterr().err


@pytest.mark.filterwarnings("error::RuntimeWarning")
def test_training_refuses_a_scaling_that_is_not_finite_rather_than_return_it(demo_and_selection):
    """Found by a user audit: wheel commands of 1e200 trained a bundle whose output_std was inf
    (numpy's overflow warning on the terminal, exit 0). One LearningError naming the command."""
    demo, _ = demo_and_selection
    cmd = demo.cmd.copy()
    cmd[::3, 0] = 1e200
    huge = replace(demo, cmd=cmd, source="huge.mcap")
    with pytest.raises(LearningError, match="huge.mcap: cannot scale wheel command right_wheel_tenth_in_s"):
        train(huge, select(huge), seeds=[0], **FAST)
