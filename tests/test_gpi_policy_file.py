"""Tests of the policy file: arrays bound to their metadata, fingerprint, option checks."""

from __future__ import annotations

import hashlib
import json

import numpy as np
import pytest

import gpi
import sim


@pytest.fixture(scope="module")
def scenario():
    return sim.course()


@pytest.fixture(scope="module")
def policy(scenario):
    return gpi.solve(scenario, gpi.Grid.small(), progress=False)


@pytest.fixture()
def saved(policy, tmp_path):
    path = policy.save(tmp_path / "policy.npz")
    with np.load(path) as data:
        arrays = {"values": data["values"], "actions": data["actions"]}
        meta = json.loads(str(data["meta"]))
    return path, arrays, meta


def _write(path, arrays, meta, *, rechecksum=False):
    if rechecksum:  # a forger who also recomputes the meta checksum
        body = {k: v for k, v in meta.items() if k != "checksum"}
        text = json.dumps(body, sort_keys=True, separators=(",", ":")).encode()
        meta["checksum"] = hashlib.sha256(text).hexdigest()
    np.savez(path, **arrays, meta=np.array(json.dumps(meta)))
    return path


def test_the_file_records_shapes_dtypes_and_checksums(saved, policy):
    _, arrays, meta = saved
    for name in ("values", "actions"):
        record = meta["arrays"][name]
        assert record["shape"] == list(arrays[name].shape)
        assert record["dtype"] == arrays[name].dtype.str
        assert record["sha256"] == hashlib.sha256(arrays[name].tobytes()).hexdigest()
    assert len(meta["checksum"]) == 64 and meta["n_t"] == policy.n_t


def test_swapped_grid_sizes_are_refused(saved, scenario, tmp_path):
    _, arrays, meta = saved
    meta["grid"]["n_x"], meta["grid"]["n_theta"] = meta["grid"]["n_theta"], meta["grid"]["n_x"]
    bad = _write(tmp_path / "swapped.npz", arrays, meta)
    with pytest.raises(gpi.PolicyFileError, match="metadata checksum does not match"):
        gpi.Policy.load(bad, scenario)
    # even with a recomputed checksum the shapes no longer fit the grid
    _write(bad, arrays, meta, rechecksum=True)
    with pytest.raises(gpi.PolicyFileError, match=r"n_theta=11, n_x=12"):
        gpi.Policy.load(bad, scenario)


def test_a_reversed_values_array_is_refused(saved, scenario, tmp_path):
    _, arrays, meta = saved
    arrays = {**arrays, "values": np.ascontiguousarray(arrays["values"][::-1])}
    bad = _write(tmp_path / "reversed.npz", arrays, meta)
    with pytest.raises(gpi.PolicyFileError, match="the values checksum does not match"):
        gpi.Policy.load(bad, scenario)


def test_a_reshaped_array_is_refused(saved, scenario, tmp_path):
    _, arrays, meta = saved
    arrays = {**arrays, "actions": arrays["actions"].reshape(arrays["actions"].shape[0], -1)}
    bad = _write(tmp_path / "reshaped.npz", arrays, meta)
    with pytest.raises(gpi.PolicyFileError, match="actions has shape"):
        gpi.Policy.load(bad, scenario)


@pytest.mark.parametrize(
    ("section", "key", "value"),
    [
        ("grid", "extent", 2.5),
        ("grid", "concentration", 2.0),
        ("params", "gamma", 0.9),
        ("options", "safety_margin", 0.0),
        (None, "scenario", "elsewhere"),
    ],
)
def test_edited_meta_is_refused(saved, scenario, tmp_path, section, key, value):
    _, arrays, meta = saved
    (meta if section is None else meta[section])[key] = value
    bad = _write(tmp_path / "edited.npz", arrays, meta)
    with pytest.raises(gpi.PolicyFileError, match="metadata checksum does not match"):
        gpi.Policy.load(bad, scenario)


@pytest.mark.parametrize(
    ("key", "value", "match"),
    [
        ("lookahead", "no", "lookahead must be a bool, got 'no'"),
        ("horizon", 3, "horizon must be 1 or 2, got 3"),
        ("candidates", [1, 5], r"candidates must be two ints >= 2"),
    ],
)
def test_bad_stored_options_are_refused(saved, scenario, tmp_path, key, value, match):
    _, arrays, meta = saved
    meta["options"][key] = value
    bad = _write(tmp_path / "option.npz", arrays, meta, rechecksum=True)
    with pytest.raises(gpi.PolicyFileError, match=match):
        gpi.Policy.load(bad, scenario)


def test_out_of_range_and_float_actions_are_refused(saved, scenario, tmp_path):
    _, arrays, meta = saved
    for actions, match in (
        (arrays["actions"].astype(np.int64) + 65536, r"outside the grid's"),  # int16 would wrap
        (arrays["actions"].astype(np.float64) + 0.7, "integer control indices"),
        (arrays["actions"].astype(np.int32) - 1, r"outside the grid's"),
    ):
        meta2 = json.loads(json.dumps(meta))
        meta2["arrays"]["actions"] = {
            "shape": list(actions.shape),
            "dtype": actions.dtype.str,
            "sha256": hashlib.sha256(np.ascontiguousarray(actions).tobytes()).hexdigest(),
        }
        tampered = {**arrays, "actions": actions}
        bad = _write(tmp_path / "actions.npz", tampered, meta2, rechecksum=True)
        with pytest.raises(gpi.PolicyFileError, match=match):
            gpi.Policy.load(bad, scenario)


def test_the_constructor_refuses_float_and_out_of_range_actions(policy, scenario):
    args = (scenario, policy.grid, policy.params, policy.values)
    with pytest.raises(TypeError, match="actions must be an integer array"):
        gpi.Policy(*args, policy.actions.astype(float))
    with pytest.raises(ValueError, match=r"actions must be control indices in \[0, 15\)"):
        gpi.Policy(*args, policy.actions.astype(np.int64) + 65536)
    with pytest.raises(TypeError, match="lookahead must be a bool, got 'no'"):
        gpi.Policy(*args, policy.actions, lookahead="no")


def test_an_unknown_load_option_is_a_type_error_naming_it(saved, scenario):
    path = saved[0]
    with pytest.raises(TypeError, match="'bogus'") as info:
        gpi.Policy.load(path, scenario, bogus=1)
    assert not isinstance(info.value, gpi.PolicyFileError)
    with pytest.raises(ValueError, match="horizon must be 1 or 2, got 5") as info:
        gpi.Policy.load(path, scenario, horizon=5)
    assert not isinstance(info.value, gpi.PolicyFileError)
    assert gpi.Policy.load(path, scenario, horizon=1, quadrature=3).horizon == 1


def test_a_directory_is_refused(scenario, tmp_path):
    with pytest.raises(gpi.PolicyFileError, match="directory|not a readable"):
        gpi.Policy.load(tmp_path, scenario)


def test_an_old_format_version_is_refused(saved, scenario, tmp_path):
    _, arrays, meta = saved
    meta["version"] = 1
    bad = _write(tmp_path / "old.npz", arrays, meta, rechecksum=True)
    with pytest.raises(gpi.PolicyFileError, match="format version 1"):
        gpi.Policy.load(bad, scenario)


def test_the_fingerprint_covers_exactly_what_the_mdp_depends_on(saved, scenario):
    path = saved[0]
    # not the run length, the start or the name
    same = (
        scenario.replace(steps=100),
        scenario.replace(x0=np.array([0.0, 1.0, 0.0])),
        scenario.replace(name="renamed"),
    )
    for other in same:
        assert gpi.mdp_fingerprint(other) == gpi.mdp_fingerprint(scenario)
        loaded = gpi.Policy.load(path, other)
        x = np.array([0.3, 0.2, 0.1])
        np.testing.assert_array_equal(loaded(5, x), gpi.Policy.load(path, scenario)(5, x))
    obstacles = scenario.obstacles.copy()
    obstacles[1, 2] = 0.45
    lissajous = sim.Lissajous(A=1.9)
    changed = (
        scenario.replace(obstacles=obstacles),
        scenario.replace(noise_std=(0.05, 0.04, 0.004)),
        scenario.replace(dt=0.4),
        scenario.replace(v_range=(0.0, 0.9)),
        scenario.replace(w_range=(-1.2, 1.0)),
        scenario.replace(bounds=(-3.0, 3.0, -3.0, 3.2)),
        scenario.replace(reference=lissajous),
    )
    prints = {gpi.mdp_fingerprint(other) for other in changed}
    assert len(prints) == len(changed) and gpi.mdp_fingerprint(scenario) not in prints
    for other in changed:
        with pytest.raises(gpi.ScenarioMismatchError, match="fingerprint"):
            gpi.Policy.load(path, other)


def test_step_info_reports_the_chosen_control(policy, scenario):
    fresh = gpi.Policy(scenario, policy.grid, policy.params, policy.values, policy.actions)
    info = fresh.step_info()
    assert set(info) == {"value", "candidates_safe", "fallback", "clearance"}
    assert np.isnan(info["value"]) and info["candidates_safe"] == 0
    x = np.array([1.6, 0.1, np.pi / 2])
    u = fresh(0, x)
    info = fresh.step_info()
    assert info["value"] == pytest.approx(float(fresh.lookahead_values(0, x, u)[0]))
    assert 0 < info["candidates_safe"] <= np.prod(fresh.candidates) and not info["fallback"]
    nxt = sim.step(x, u, scenario.dt)
    assert info["clearance"] == pytest.approx(float(scenario.clearance(nxt[:2])))
    # no other candidate has a lower score among the safe ones (horizon 1 is exhaustive)
    one = gpi.Policy(scenario, policy.grid, policy.params, policy.values, policy.actions, horizon=1)
    u1 = one(0, x)
    scores = one.lookahead_values(0, x, one.candidate_controls)
    assert one.step_info()["value"] == pytest.approx(scores.min())
    np.testing.assert_array_equal(u1, one.candidate_controls[scores.argmin()])
    table = gpi.Policy(
        scenario, policy.grid, policy.params, policy.values, policy.actions, lookahead=False
    )
    table(0, x)
    assert set(table.step_info()) == set(info) and table.step_info()["candidates_safe"] in (0, 1)


def test_the_default_safety_margin_scales_with_the_noise(policy, scenario):
    args = (policy.grid, policy.params, policy.values, policy.actions)
    params = policy.params
    assert params.margin(scenario.noise_std) == pytest.approx(0.18)
    assert gpi.Policy(scenario, *args).safety_margin == pytest.approx(0.18)
    noisy = scenario.replace(noise_std=(0.08, 0.06, 0.004))
    assert gpi.Policy(noisy, *args).safety_margin == pytest.approx(0.36)
    quiet = scenario.replace(noise_std=(0.0, 0.0, 0.0))
    assert gpi.Policy(quiet, *args).safety_margin == params.safety_margin == 0.05
    assert gpi.Policy(scenario, *args, safety_margin=0.3).safety_margin == 0.3
    with pytest.raises(ValueError, match="safety_sigmas must be a finite number >= 0, got -1"):
        gpi.Parameters(safety_sigmas=-1)
    # the MDP's unsafe nodes use the same margin
    mdp = gpi.build(scenario, gpi.Grid.small())
    grid = mdp.grid
    ex, ey = np.meshgrid(grid.x_nodes, grid.y_nodes, indexing="ij")
    r = mdp.references[3]
    clearance = scenario.clearance(np.stack([r[0] + ex, r[1] + ey], axis=-1))
    np.testing.assert_array_equal(mdp.unsafe[3], clearance < 0.18)
