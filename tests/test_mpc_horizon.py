"""The CEC's horizon and gap cap chosen per scenario (mpc.horizon): the rule, the runs, the
cache."""

import json
import warnings

import numpy as np
import pytest

import mpc
import sim
from mpc.horizon import MIN_GAIN, SHARE, choose_horizon


def _random(seed):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        return sim.make_scenario(f"random-{seed}")


def _fresh(monkeypatch):
    """An empty memo, so the next choice is run or read from the disk cache."""
    monkeypatch.setattr("mpc.horizon._MEMO", {})


def _json(identity):
    return json.dumps(identity, sort_keys=True, default=lambda a: np.asarray(a).tolist())


def _build(scenario):
    return lambda s: mpc.CEC(scenario, s)


def _runs_as_set(chosen, scenario, seed, horizon, gap_backoff, against):
    """``chosen`` runs ``seed`` exactly as the CEC of that horizon and cap set (which makes
    no choice), and tracks it better than 0.7 of the one with ``against`` changed, without
    a collision."""
    fixed = mpc.CEC(scenario, horizon=horizon, gap_backoff=gap_backoff)
    assert fixed.horizon_choice is None
    a = sim.simulate(chosen, scenario, seed=seed)
    b = sim.simulate(fixed, scenario, seed=seed)
    np.testing.assert_array_equal(a.states, b.states)
    other = {"horizon": horizon, "gap_backoff": gap_backoff, **against}
    worse = sim.simulate(mpc.CEC(scenario, **other), scenario, seed=seed)
    assert a.error_trans < 0.7 * worse.error_trans and a.collisions == 0


def test_the_chosen_horizon_is_the_fixed_horizon_controller_bit_for_bit():
    """random-29: horizon 9 waits in front of a cluster of discs that 25 goes round; the
    default takes 25, and runs exactly as mpc.CEC(horizon=25)."""
    scenario = _random(29)
    chosen = mpc.CEC(scenario)
    assert chosen.horizon == 25 and chosen.horizon_choice.horizon == 25
    errors = chosen.horizon_choice.errors
    assert set(errors) == {9, 15, 25}
    assert errors[25] < SHARE * errors[9] and errors[9] - errors[25] >= MIN_GAIN
    assert chosen.settings.gap_backoff is chosen.horizon_choice.gap_backoff is False
    _runs_as_set(chosen, scenario, 3, horizon=25, gap_backoff=False, against={"horizon": 9})


def test_the_course_keeps_horizon_9_and_its_runs():
    """Where no longer horizon tracks clearly better the first candidate is kept, and the
    controller is the fixed horizon's (so the certification of horizon 9 stands)."""
    scenario = sim.course()
    chosen = mpc.CEC(scenario)
    assert chosen.horizon == 9 and chosen.settings.gap_backoff is False
    fixed = mpc.CEC(scenario, horizon=9, gap_backoff=False)
    assert _json(chosen.identity()) == _json(fixed.identity())
    assert "horizon_candidates" not in chosen.identity()
    assert "gap_backoff" not in chosen.identity()  # (off: as the certified controller's)
    a = sim.simulate(chosen, scenario, seed=1)
    b = sim.simulate(fixed, scenario, seed=1)
    np.testing.assert_array_equal(a.controls, b.controls)
    assert chosen.horizon_choice.describe().startswith("Horizon 9: ")


def test_the_candidates_are_a_setting_and_one_candidate_is_that_horizon():
    scenario = _random(29)
    only = mpc.CEC(scenario, horizon_candidates=(12,))
    assert only.horizon == 12 and list(only.horizon_choice.errors) == [12]
    two = mpc.CEC(scenario, horizon_candidates=(9, 25))
    assert two.horizon == 25 and list(two.horizon_choice.errors) == [9, 25]
    # the first is the base: a longer first keeps itself unless another is clearly better
    assert mpc.CEC(scenario, horizon_candidates=(25, 9)).horizon == 25


@pytest.mark.parametrize(
    "value, error",
    [
        ((), ValueError),
        ((9, 9), ValueError),
        ((9, 0), ValueError),
        ((9, 1001), ValueError),
        ((9, 15.0), TypeError),
        ("9", TypeError),
        (9, TypeError),
        ((True,), TypeError),
    ],
)
def test_bad_candidates_are_refused_naming_the_field(value, error):
    with pytest.raises((ValueError, TypeError), match="horizon_candidates") as info:
        mpc.CECSettings(horizon_candidates=value)
    assert isinstance(info.value, (ValueError, TypeError))


def test_bad_arguments_of_choose_horizon_are_refused():
    scenario, settings = sim.course(), mpc.CECSettings()
    with pytest.raises(TypeError, match="scenario"):
        choose_horizon("course", settings, _build(scenario))
    with pytest.raises(TypeError, match="settings"):
        choose_horizon(scenario, {"horizon": None}, _build(scenario))
    with pytest.raises(TypeError, match="build"):
        choose_horizon(scenario, settings, None)
    with pytest.raises(TypeError, match="cache"):
        choose_horizon(scenario, settings, _build(scenario), cache="yes")


def test_the_nlp_does_not_choose():
    assert mpc.NLPSettings.from_cec(mpc.CECSettings()).horizon == 9
    assert mpc.NLPSettings.from_cec(mpc.CECSettings(horizon_candidates=(12, 20))).horizon == 12
    with pytest.raises(ValueError, match="horizon"):
        mpc.NLPSettings(horizon=None)


def test_a_candidate_that_cannot_be_built_is_left_out():
    """A candidate whose controller cannot be built for the scenario (a ValueError, e.g.
    a reference not valid that far ahead) is skipped; with none left, the error is raised."""
    scenario = sim.course()

    def build(settings):
        if settings.horizon == 15:
            raise ValueError("no reference that far ahead")
        return mpc.CEC(scenario, settings)

    choice = choose_horizon(scenario, mpc.CECSettings(q=0.011), build, cache=False)
    assert choice.horizon == 9 and list(choice.errors) == [9, 25]
    assert list(choice.runs) == [(9, False), (25, False), (9, True)]

    def no_cap(settings):
        if settings.gap_backoff:
            raise ValueError("no gap cap here")
        return mpc.CEC(scenario, settings)

    choice = choose_horizon(scenario, mpc.CECSettings(q=0.013), no_cap, cache=False)
    assert list(choice.runs) == [(9, False), (15, False), (25, False)]
    assert choice.gap_backoff is False

    def never(settings):
        raise ValueError(f"horizon {settings.horizon} is refused")

    with pytest.raises(ValueError, match="horizon 9 is refused"):
        choose_horizon(scenario, mpc.CECSettings(q=0.012), never, cache=False)


def test_the_choice_is_cached_on_disk_and_loaded(tmp_path, monkeypatch):
    monkeypatch.setenv("SAFE_TRACKING_CACHE_DIR", str(tmp_path))
    scenario = _random(29)
    _fresh(monkeypatch)
    a = choose_horizon(scenario, mpc.CECSettings(), _build(scenario))
    assert not a.loaded and a.path is not None and a.path.parent == tmp_path
    assert a.path.name.startswith("horizon-") and a.path.suffix == ".json"
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temporary file
    _fresh(monkeypatch)
    calls = []
    b = choose_horizon(scenario, mpc.CECSettings(), lambda s: calls.append(s))
    assert b.loaded and not calls and b.path == a.path
    assert (b.horizon, b.gap_backoff, b.runs) == (a.horizon, a.gap_backoff, a.runs)
    assert (b.errors, b.stalled, b.escapes, b.collided) == (
        a.errors,
        a.stalled,
        a.escapes,
        a.collided,
    )
    # other settings, another key: run again
    _fresh(monkeypatch)
    c = choose_horizon(scenario, mpc.CECSettings(q=0.02), _build(scenario))
    assert not c.loaded and c.path != a.path


@pytest.mark.parametrize(
    "damage",
    [
        "garbage",
        "other key",
        "empty rows",
        "other horizon",
        "repeated run",
        "nan error",
        "altered error",
        "no digest",
    ],
)
def test_a_corrupt_or_altered_choice_file_is_run_again(tmp_path, monkeypatch, damage):
    monkeypatch.setenv("SAFE_TRACKING_CACHE_DIR", str(tmp_path))
    scenario = _random(29)
    _fresh(monkeypatch)
    a = choose_horizon(scenario, mpc.CECSettings(), _build(scenario))
    record = json.loads(a.path.read_text())
    if damage == "garbage":
        a.path.write_text("{not json")
    elif damage == "other key":
        a.path.write_text(json.dumps({**record, "key": "0" * 64}))
    elif damage == "empty rows":
        a.path.write_text(json.dumps({**record, "runs": []}))
    elif damage == "other horizon":
        rows = [[1000, *row[1:]] for row in record["runs"]]
        a.path.write_text(json.dumps({**record, "runs": rows}))
    elif damage == "repeated run":
        rows = record["runs"] + record["runs"][:1]
        a.path.write_text(json.dumps({**record, "runs": rows}))
    elif damage == "nan error":
        rows = [[*row[:2], float("nan"), *row[3:]] for row in record["runs"]]
        a.path.write_text(json.dumps({**record, "runs": rows}))
    elif damage == "altered error":  # well-formed, and it would choose another horizon
        chosen = (a.horizon, a.gap_backoff)
        rows = [
            [*row[:2], 1e3 if (row[0], row[1]) == chosen else 0.0, *row[3:]]
            for row in record["runs"]
        ]
        a.path.write_text(json.dumps({**record, "runs": rows}))
    else:
        a.path.write_text(json.dumps({k: v for k, v in record.items() if k != "sha256"}))
    _fresh(monkeypatch)
    with pytest.warns(RuntimeWarning, match="horizon choice cache"):
        b = choose_horizon(scenario, mpc.CECSettings(), _build(scenario))
    assert not b.loaded and b.horizon == a.horizon and b.runs == a.runs
    _fresh(monkeypatch)
    assert choose_horizon(scenario, mpc.CECSettings(), _build(scenario)).loaded  # rewritten


def test_an_unusable_cache_folder_warns_and_the_choice_is_kept_in_memory(tmp_path, monkeypatch):
    afile = tmp_path / "afile"
    afile.write_text("")
    monkeypatch.setenv("SAFE_TRACKING_CACHE_DIR", str(afile / "cache"))
    scenario = sim.course()
    _fresh(monkeypatch)
    with pytest.warns(RuntimeWarning, match="cannot be written"):
        cec = mpc.CEC(scenario, path_field=False)
    assert cec.horizon == 9 and cec.horizon_choice.path is None


def test_without_the_cache_nothing_is_written(tmp_path, monkeypatch):
    monkeypatch.setenv("SAFE_TRACKING_CACHE_DIR", str(tmp_path))
    scenario = sim.course()
    _fresh(monkeypatch)
    choice = choose_horizon(scenario, mpc.CECSettings(), _build(scenario), cache=False)
    assert choice.path is None and not choice.loaded
    assert not list(tmp_path.glob("horizon-*"))


def test_a_cache_dir_that_is_a_file_is_refused(tmp_path):
    afile = tmp_path / "afile"
    afile.write_text("")
    scenario = sim.course()
    with pytest.raises(ValueError, match="cache_dir"):
        choose_horizon(scenario, mpc.CECSettings(), _build(scenario), cache_dir=afile)


def test_the_gap_cap_is_chosen_where_it_lets_the_plan_through_and_runs_as_set():
    """random-22: the reference runs through a gap m_1 leaves open and the later back-offs
    close; the noise-free run with the cap (``gap_backoff``) tracks it at less than half
    the error, so the default takes it, and runs exactly as ``gap_backoff=True``; a
    horizon set still has the cap chosen, a cap set is kept."""
    scenario = _random(22)
    chosen = mpc.CEC(scenario)
    choice = chosen.horizon_choice
    assert (chosen.horizon, chosen.settings.gap_backoff) == (9, True)
    assert choice.gap_backoff is True and list(choice.runs)[-1] == (9, True)
    cap, base = choice.runs[(9, True)], choice.runs[(9, False)]
    assert cap.error < SHARE * base.error and base.error - cap.error >= MIN_GAIN
    assert "gap cap on" in choice.describe() and "9 with the gap cap" in choice.describe()
    assert chosen.identity()["gap_backoff"] is True
    _runs_as_set(chosen, scenario, 2, horizon=9, gap_backoff=True, against={"gap_backoff": False})
    only_cap = mpc.CEC(scenario, horizon=9)  # the horizon set: the cap alone is chosen
    assert list(only_cap.horizon_choice.runs) == [(9, False), (9, True)]
    assert only_cap.settings.gap_backoff is True
    kept = mpc.CEC(scenario, gap_backoff=False)  # the cap set: the horizons alone
    assert all(not cap for _, cap in kept.horizon_choice.runs)
    assert kept.settings.gap_backoff is False


def test_the_cap_is_not_run_where_it_cannot_act():
    """Without a gap the cap can act on (moving discs; a lone disc in a wide box) the
    run with it would be the run without it: it is not made, and the cap stays off."""
    alone = sim.course().replace(obstacles=np.array([[0.0, 0.0, 0.1]]), name="alone")
    for scenario in (alone, sim.make_scenario("crossing")):
        cec = mpc.CEC(scenario, horizon=9)
        assert list(cec.horizon_choice.runs) == [(9, False)]
        assert cec.settings.gap_backoff is False and not cec.caps_gaps
    assert mpc.CEC(alone, horizon=9, gap_backoff=True).caps_gaps is False


@pytest.mark.parametrize("value", [0, 1, "yes", 1.0])
def test_a_gap_cap_that_is_not_a_bool_or_none_is_refused(value):
    with pytest.raises(TypeError, match="gap_backoff must be True or False or None"):
        mpc.CECSettings(gap_backoff=value)


class _Counting:
    """A controller that counts its calls (and passes everything else on)."""

    def __init__(self, inner):
        self.inner, self.calls = inner, 0
        self.caps_gaps = inner.caps_gaps

    def reset(self):
        self.inner.reset()

    def step_info(self):
        return self.inner.step_info()

    def __call__(self, k, x):
        self.calls += 1
        return self.inner(k, x)


def test_a_long_scenario_is_chosen_on_its_first_probe_steps():
    """A scenario of 1,000 steps is chosen on its first PROBE_STEPS (its cost bounded);
    one within them runs whole."""
    from mpc.horizon import PROBE_STEPS

    made = []

    def build(scenario):
        def one(settings):
            made.append(_Counting(mpc.CEC(scenario, settings)))
            return made[-1]

        return one

    long = sim.course().replace(steps=1000, name="course-1000-steps")
    choice = choose_horizon(long, mpc.CECSettings(), build(long), cache=False)
    assert choice.horizon == 9 and [c.calls for c in made] == [PROBE_STEPS] * len(made)
    made.clear()
    short = sim.course().replace(steps=60, name="course-60-steps")
    choose_horizon(short, mpc.CECSettings(), build(short), cache=False)
    assert made and all(c.calls == 60 for c in made)
