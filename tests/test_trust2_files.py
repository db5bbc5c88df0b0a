"""Trust round 2, issue 18 class 6 (and the file limits of class 2): a scenario file that is
not a readable regular file of UTF-8 TOML, or a file that is deep, huge or of the wrong
types, is a ValueError naming the file; nothing hangs, nothing is a traceback."""

import os
import signal
import stat
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import sim
from sim.scenarios.files import MAX_FILE_BYTES

ROOT = Path(__file__).resolve().parent.parent
CIRCLE = '[reference]\ntype = "circle"\n'
SETTINGS = settings(
    max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)


@pytest.fixture
def no_hang():
    """Fail (SIGALRM) rather than hang for ever."""
    if not hasattr(signal, "SIGALRM"):
        yield
        return

    def timeout(signum, frame):
        raise TimeoutError("the call blocked")

    old = signal.signal(signal.SIGALRM, timeout)
    signal.alarm(10)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


def _refused(path, match: str) -> ValueError:
    """load_scenario and make_scenario both refuse ``path`` with a ValueError naming it."""
    for load in (sim.load_scenario, sim.make_scenario):
        with pytest.raises(ValueError, match=match) as info:
            load(path)
        assert str(path) in str(info.value)
        assert "\n" not in str(info.value)
    return info.value


def test_deeply_nested_arrays_are_a_value_error_naming_the_file(tmp_path):
    deep = tmp_path / "deep.toml"
    deep.write_text("x0 = " + "[" * 5000 + "]" * 5000 + "\n" + CIRCLE)
    _refused(deep, "nested too deeply")
    # nested less deeply than the parser's limit: the key's type is wrong
    nested = tmp_path / "nested.toml"
    nested.write_text("x0 = " + "[" * 200 + "1" + "]" * 200 + "\n" + CIRCLE)
    _refused(nested, "x0 must be a list of 3 numbers")
    dotted = tmp_path / "dotted.toml"
    dotted.write_text("a" + ".a" * 3000 + " = 1\n" + CIRCLE)
    _refused(dotted, "unknown key 'a'")


def test_a_deep_file_is_one_error_line_from_a_script(tmp_path):
    deep = tmp_path / "deep.toml"
    deep.write_text("a = " + "[" * 5000 + "]" * 5000 + "\n")
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    env.pop("SAFE_TRACKING_TRACEBACK", None)
    out = subprocess.run(
        [sys.executable, str(ROOT / "examples" / "track.py"), "--scenario", str(deep)],
        capture_output=True,
        text=True,
        timeout=120,
        env=env,
    )
    assert out.returncode == 2
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and "error:" in lines[0] and "nested too deeply" in lines[0]
    assert str(deep) in lines[0]


def test_a_directory_and_a_path_under_a_file_are_value_errors(tmp_path):
    folder = tmp_path / "dir.toml"
    folder.mkdir()
    _refused(folder, "must be a regular file, got a folder")
    plain = tmp_path / "plain"
    plain.write_text("x")
    _refused(plain / "x.toml", "cannot read the scenario file: Not a directory")


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="no FIFOs here")
def test_a_fifo_does_not_hang(tmp_path, no_hang):
    fifo = tmp_path / "x.toml"
    os.mkfifo(fifo)
    _refused(fifo, "must be a regular file, got a FIFO")
    with pytest.raises(ValueError, match="not a regular file"):
        sim.course().save(fifo)  # writing would wait for a reader


@pytest.mark.skipif(not os.path.exists("/dev/zero"), reason="no /dev/zero")
def test_a_device_is_refused_without_reading_it(no_hang):
    with pytest.raises(ValueError, match="/dev/zero: .*must be a regular file, got a device"):
        sim.load_scenario("/dev/zero")


def test_an_unreadable_file_is_a_value_error(tmp_path, monkeypatch):
    path = tmp_path / "secret.toml"
    path.write_text(CIRCLE)
    real_open = os.open

    def denied(file, flags, *args):
        if os.fspath(file) == str(path):
            raise PermissionError(13, "Permission denied", str(file))
        return real_open(file, flags, *args)

    monkeypatch.setattr(os, "open", denied)
    _refused(path, "cannot read the scenario file: Permission denied")


@pytest.mark.skipif(not hasattr(os, "geteuid") or os.geteuid() == 0, reason="root reads every file")
def test_a_file_without_read_permission_is_a_value_error(tmp_path):
    path = tmp_path / "secret.toml"
    path.write_text(CIRCLE)
    path.chmod(0)
    try:
        _refused(path, "Permission denied")
    finally:
        path.chmod(stat.S_IRUSR | stat.S_IWUSR)


def test_missing_files_and_links(tmp_path):
    with pytest.raises(FileNotFoundError, match="does not exist") as info:
        sim.load_scenario(tmp_path / "none.toml")
    assert isinstance(info.value, ValueError)  # the documented ValueError too
    target = tmp_path / "real.toml"
    target.write_text(CIRCLE)
    link = tmp_path / "link.toml"
    link.symlink_to(target)
    assert sim.load_scenario(link).name == "link"
    dangling = tmp_path / "dangling.toml"
    dangling.symlink_to(tmp_path / "gone.toml")
    with pytest.raises(FileNotFoundError, match="does not exist"):
        sim.make_scenario(dangling)
    loop = tmp_path / "loop.toml"
    loop.symlink_to(loop)
    _refused(loop, "cannot read the scenario file")


@pytest.mark.parametrize("name", ["X.TOML", "Lab.Toml", "a.b.toml"])
def test_the_toml_suffix_is_matched_in_any_case(tmp_path, name):
    path = tmp_path / name
    path.write_text(CIRCLE)
    stem = name[: -len(".toml")]
    assert sim.load_scenario(path).name == stem
    assert sim.make_scenario(str(path)).name == stem
    assert sim.make_scenario(path).name == stem
    with pytest.raises(ValueError, match="not ending in '.toml'"):
        sim.register_scenario(name, sim.course)


def test_a_file_with_another_suffix_keeps_its_whole_name(tmp_path):
    path = tmp_path / "lab.txt"
    path.write_text(CIRCLE)
    assert sim.load_scenario(path).name == "lab.txt"
    with pytest.raises(ValueError, match="unknown scenario"):
        sim.make_scenario(str(path))  # only .toml names are taken for files


def test_a_file_too_large_is_refused_before_it_is_read(tmp_path):
    big = tmp_path / "big.toml"
    with open(big, "wb") as file:
        file.truncate(MAX_FILE_BYTES + 1)  # sparse: nothing to read
    _refused(big, f"at most MAX_FILE_BYTES = {MAX_FILE_BYTES} bytes, got {MAX_FILE_BYTES + 1}")


def test_encodings(tmp_path):
    bom = tmp_path / "bom.toml"
    bom.write_bytes(b"\xef\xbb\xbf" + CIRCLE.encode())
    assert sim.load_scenario(bom).name == "bom"  # a UTF-8 byte-order mark is allowed
    utf16 = tmp_path / "utf16.toml"
    utf16.write_bytes(CIRCLE.encode("utf-16"))
    _refused(utf16, "not a UTF-8 text file")
    latin = tmp_path / "latin.toml"
    latin.write_bytes(b'name = "caf\xe9"\n' + CIRCLE.encode())
    _refused(latin, "not a UTF-8 text file")
    nul = tmp_path / "nul.toml"
    nul.write_bytes(b"dt = 0.5\x00\n" + CIRCLE.encode())
    _refused(nul, "not valid TOML")


BAD_TYPES = [
    ('[reference]\ntype = ["circle"]\n', r"reference.type must be one of .* got \['circle'\]"),
    ("[reference]\ntype = {a = 1}\n", r"reference.type must be one of .* got \{'a': 1\}"),
    ("[reference]\ntype = 3\n", "reference.type must be one of .* got 3"),
    ('[[reference]]\ntype = "circle"\n', "reference must be a table"),
    ("name = 5\n" + CIRCLE, "name must be a string, got 5"),
    ("dt = 1979-05-27\n" + CIRCLE, "dt must be a number, got datetime.date"),
    ("steps = 10:00:00\n" + CIRCLE, "steps must be an integer"),
    ("x0 = [0, 0, true]\n" + CIRCLE, "x0 must be a list of 3 numbers"),
    ('x0 = [0, "0", 1]\n' + CIRCLE, "x0 must be a list of 3 numbers"),
    ("x0 = {x = 1}\n" + CIRCLE, "x0 must be a list of 3 numbers"),
    ('obstacles = [[1, 1, 0.5], "a"]\n' + CIRCLE, "obstacles must be a list of"),
    ("obstacles = [[[1, 1, 0.5]]]\n" + CIRCLE, "obstacles must be a list of"),
    ("a = " + "1" * 5000 + "\n" + CIRCLE, "not valid TOML: Exceeds the limit"),
    ("steps = " + "9" * 400 + "\n" + CIRCLE, r"steps must be an int in \[1, 1000000\]"),
    ("dt = " + "9" * 400 + "\n" + CIRCLE, "dt must be a number"),
    ("steps = 1000001\n" + CIRCLE, r"steps must be an int in \[1, 1000000\]"),
    (CIRCLE + "period = 1000000000\n", "period must be an int <= MAX_PERIOD = 1000000"),
    ("x0 = [0, 0, 0]\n" + CIRCLE + "center = [1e300, 0]\n", "positions must lie within"),
    ("obstacles = [[1e308, 1e308, 1.7e308]]\nx0 = [0, 0, 0]\n" + CIRCLE, "COORDINATE_LIMIT"),
    ('[reference]\ntype = "waypoints"\npoints = []\n', "at least 3 distinct points, got"),
    ('[reference]\ntype = "waypoints"\npoints = [[0, 0]]\n', "at least 3 distinct points"),
    ('[reference]\ntype = "waypoints"\npoints = [[0, 0], [1, 0], [true, 1]]\n',
     "reference.points must be a list of"),
    ('[reference]\ntype = "waypoints"\npoints = [[0, 0], [1, 0], [1, 1]]\nspeed = 1e-7\n',
     "MAX_PERIOD"),
    ('[reference]\ntype = "waypoints"\npoints = [[0, 0], [1, 0], [1, 1]]\nspeed = 5e-324\n',
     r"speed \* dt must be a positive finite distance"),
    ('[reference]\ntype = "waypoints"\nclosed = false\n'
     "points = [[0, 0], [1, 0], [1.0000000001, 0], [2, 1]]\n",
     r"points\[1\] = \[1.0, 0.0\] and points\[2\]"),
]  # fmt: skip


@pytest.mark.parametrize("text, match", BAD_TYPES)
def test_values_of_the_wrong_type_or_size_name_the_file_and_key(tmp_path, text, match):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    _refused(path, match)


def test_too_many_waypoints_in_a_file(tmp_path):
    rows = ", ".join(f"[{i}, {i % 7}]" for i in range(sim.references.MAX_WAYPOINTS + 1))
    path = tmp_path / "many.toml"
    path.write_text(f'[reference]\ntype = "waypoints"\npoints = [{rows}]\n')
    assert path.stat().st_size < MAX_FILE_BYTES
    _refused(path, "at most MAX_WAYPOINTS = 10000 points")


def test_save_refuses_directories_and_overlong_text(tmp_path):
    folder = tmp_path / "d.toml"
    folder.mkdir()
    with pytest.raises(ValueError, match="not a regular file"):
        sim.course().save(folder)
    with pytest.raises(ValueError, match="cannot write the scenario file"):
        sim.course().save(tmp_path / "missing" / "x.toml")
    target = tmp_path / "long.toml"
    with pytest.raises(ValueError, match="at most MAX_FILE_BYTES"):
        sim.course().replace(name="n" * MAX_FILE_BYTES).save(target)
    assert not target.exists()


def test_a_saved_scenario_of_many_waypoints_reads_back(tmp_path):
    phi = np.linspace(0, 2 * np.pi, sim.references.MAX_WAYPOINTS, endpoint=False)
    radius = 2.0 + 0.2 * np.sin(5 * phi)
    points = np.column_stack([radius * np.cos(phi), radius * np.sin(phi)])
    sc = sim.course().replace(
        reference=sim.Waypoints(points, speed=0.5), x0=[points[0, 0], points[0, 1], 1.6]
    )
    path = sc.save(tmp_path / "many.toml")
    assert path.stat().st_size <= MAX_FILE_BYTES
    assert sim.load_scenario(path).fingerprint() == sc.fingerprint()


# ----------------------------------------------------------------------- property tests

KEYS = ["name", "dt", "steps", "x0", "noise_std", "v_range", "w_range", "bounds", "obstacles"]
REF_KEYS = ["type", "A", "B", "period", "ratio", "delta", "center", "radius", "clockwise"]
REF_KEYS += ["points", "speed", "closed", "dt", "bogus"]


def _toml_key(key: str) -> str:
    return key if key.replace("_", "").isalnum() and key.isascii() else '"' + key + '"'


scalars = st.one_of(
    st.integers(-(10**20), 10**20),
    st.floats(allow_nan=True, allow_infinity=True),
    st.booleans(),
    st.text(st.characters(codec="utf-8", exclude_categories=("Cs", "Cc")), max_size=8),
    st.sampled_from(["1979-05-27", "07:32:00", "1979-05-27T07:32:00Z"]),
    st.sampled_from(["circle", "lissajous", "lemniscate", "waypoints", "spiral"]),
)


def _toml_value(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if value != value:
            return "nan"
        if value in (float("inf"), float("-inf")):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    if isinstance(value, list):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{_toml_key(k)} = {_toml_value(v)}" for k, v in value.items()) + "}"
    if value in ("1979-05-27", "07:32:00", "1979-05-27T07:32:00Z"):
        return value
    return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'


values = st.recursive(
    scalars,
    lambda inner: st.one_of(
        st.lists(inner, max_size=5),
        st.dictionaries(st.sampled_from(["a", "b", "x"]), inner, max_size=3),
    ),
    max_leaves=12,
)
numbers = st.one_of(st.integers(-5, 5), st.floats(-5, 5))
good_values = {
    "dt": st.floats(0.05, 1.0),
    "steps": st.integers(1, 300),
    "x0": st.lists(numbers, min_size=3, max_size=3),
    "obstacles": st.lists(st.lists(numbers, min_size=3, max_size=3), max_size=3),
    "points": st.lists(st.lists(numbers, min_size=2, max_size=2), min_size=0, max_size=6),
    "speed": st.floats(0.0, 2.0),
    "period": st.integers(-2, 300),
}


@st.composite
def documents(draw):
    """A TOML document of scenario-like keys, some of the right type, some not."""
    lines = []
    for key in draw(st.lists(st.sampled_from([*KEYS, "extra"]), unique=True, max_size=5)):
        if draw(st.integers(0, 9)) == 0:  # nested arrays, up to beyond the parser's depth
            depth = draw(st.integers(1, 3000))
            lines.append(f"{_toml_key(key)} = {'[' * depth}{']' * depth}")
            continue
        value = draw(good_values[key] if key in good_values and draw(st.booleans()) else values)
        lines.append(f"{_toml_key(key)} = {_toml_value(value)}")
    if draw(st.booleans()):
        lines.append("[reference]")
        kind = draw(st.sampled_from(["circle", "lissajous", "lemniscate", "waypoints", "x"]))
        kind = draw(st.sampled_from([kind, kind, kind, draw(values)]))  # or of any type
        lines.append(f"type = {_toml_value(kind)}")
        for key in draw(st.lists(st.sampled_from(REF_KEYS[1:]), unique=True, max_size=4)):
            value = draw(good_values[key] if key in good_values and draw(st.booleans()) else values)
            lines.append(f"{_toml_key(key)} = {_toml_value(value)}")
    return "\n".join(lines) + "\n"


def _load_or_value_error(path: Path) -> None:
    try:
        scenario = sim.load_scenario(path)
    except ValueError as exc:
        assert str(path) in str(exc), exc
        return
    assert isinstance(scenario, sim.Scenario)


@SETTINGS
@given(text=documents())
def test_property_random_toml_documents_load_or_name_the_file(tmp_path, text):
    path = tmp_path / "random.toml"
    path.write_text(text, encoding="utf-8")
    _load_or_value_error(path)


@SETTINGS
@given(data=st.binary(max_size=400))
def test_property_random_bytes_load_or_name_the_file(tmp_path, data):
    path = tmp_path / "bytes.toml"
    path.write_bytes(data)
    _load_or_value_error(path)


@SETTINGS
@given(cut=st.integers(0, 10_000), flip=st.integers(0, 10_000), byte=st.integers(0, 255))
def test_property_a_damaged_valid_file_loads_or_names_the_file(tmp_path, cut, flip, byte):
    good = sim.make_scenario("waypoints-lab").save(tmp_path / "good.toml").read_bytes()
    damaged = bytearray(good[: cut % (len(good) + 1)])
    if damaged:
        damaged[flip % len(damaged)] = byte
    path = tmp_path / "damaged.toml"
    path.write_bytes(bytes(damaged))
    _load_or_value_error(path)
