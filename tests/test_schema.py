"""One schema helper, the same messages for scenario, campaign and training files.

Each malformed-file case is written into each of the three kinds of file, at a key each
kind has; the message must be the same one line, ``FILE: KEY: WHAT``, whatever the kind.
"""

from __future__ import annotations

import pytest

from sitl_bridge.config import ScenarioError, load_scenario
from sitl_bridge.errors import UsageError
from sitl_bridge.evaluation.campaign import CampaignError, load_campaign
from sitl_bridge.rl.train_config import TrainConfigError, load_train_config
from sitl_bridge.schema import MAX_ARRAY_ITEMS, SchemaError, Table, check_shape, dataclass_from_table

SCENARIO = 'name = "t"\nduration_s = 1.0\n[[command]]\naxis = "pitch"\nsteps = [[0.0, 5.0]]\n'
CAMPAIGN = 'name = "t"\nruns = 2\ncontrollers = ["pid"]\nduration_s = 1.0\n'
TRAINING = "timesteps = 10\ngamma = 1.0\n[env]\nepisode_s = 1.0\n"

# (kind, text with a float key K = 1.0 at the top level, the float key, loader, error type)
KINDS = [
    ("scenario", SCENARIO, "duration_s", load_scenario, ScenarioError),
    ("campaign", CAMPAIGN, "duration_s", load_campaign, CampaignError),
    (
        "training",
        TRAINING,
        "gamma",
        load_train_config,
        TrainConfigError,
    ),
]

CASES = [
    # (case, replacement of "KEY = 1.0", the message after "FILE: ")
    ("nan", "KEY = nan", "KEY: must be finite, got nan"),
    ("inf", "KEY = inf", "KEY: must be finite, got inf"),
    ("-inf", "KEY = -inf", "KEY: must be finite, got -inf"),
    ("string", 'KEY = "x"', "KEY: expected float, got str 'x'"),
    ("bool", "KEY = true", "KEY: expected float, got bool True"),
    ("overflow", "KEY = 1" + "0" * 400, "KEY: number too large (401 digits)"),
    ("misspelt", "KEYy = 1.0", "KEYy: unknown key (did you mean 'KEY'?)"),
    ("huge-array", "KEY = 1.0\nzz = [" + "0, " * (MAX_ARRAY_ITEMS + 1) + "]", f"zz: array of {MAX_ARRAY_ITEMS + 1} items"),
    ("deep", "KEY = 1.0\nzz = " + "[" * 20 + "]" * 20, "nested deeper than 8 levels"),
    ("long-string", 'KEY = 1.0\nzz = "' + "x" * 5000 + '"', "zz: string of 5000 characters"),
]


@pytest.mark.parametrize(("kind", "text", "key", "load", "error"), KINDS, ids=[k[0] for k in KINDS])
@pytest.mark.parametrize(("case", "line", "message"), CASES, ids=[c[0] for c in CASES])
def test_the_same_message_in_every_kind_of_file(tmp_path, kind, text, key, load, error, case, line, message):
    good = f"{key} = 1.0\n"
    assert good in text
    f = tmp_path / f"{kind}.toml"
    f.write_text(text.replace(good, line.replace("KEY", key) + "\n"), encoding="utf-8")
    with pytest.raises(error) as exc:
        load(f)
    msg = str(exc.value)
    assert isinstance(exc.value, SchemaError)
    assert msg.startswith(f"{f}: ") and message.replace("KEY", key) in msg, msg
    assert "\n" not in msg and len(msg) < 400, msg


@pytest.mark.parametrize(("kind", "text", "key", "load", "error"), KINDS, ids=[k[0] for k in KINDS])
def test_binary_and_non_utf8_files_are_refused_alike(tmp_path, kind, text, key, load, error):
    f = tmp_path / f"{kind}.toml"
    f.write_bytes(b"\x00\x01binary")
    with pytest.raises(error, match=r"binary file \(NUL byte at offset 0\)"):
        load(f)
    f.write_bytes(text.encode() + b'\ndescription = "caf\xe9"\n')
    with pytest.raises(error, match=r"not UTF-8 text \(byte 0xe9"):
        load(f)
    f.write_text(text + "= broken\n")
    with pytest.raises(error, match="invalid TOML"):
        load(f)
    with pytest.raises(error, match="cannot read" if kind != "scenario" else "no such scenario file"):
        load(tmp_path / "missing.toml")  # a scenario argument may be a name: resolved first


def test_the_good_files_load(tmp_path):
    for kind, text, _key, load, _error in KINDS:
        f = tmp_path / f"{kind}.toml"
        f.write_text(text)
        assert load(f) is not None


def test_a_campaign_error_is_still_a_usage_error():
    assert issubclass(CampaignError, UsageError) and issubclass(CampaignError, SchemaError)


def test_table_reports_location_and_range():
    t = Table({"a": {"b": 3}}, "", "f.toml", ("a",))
    sub = t.table("a", ("b",))
    with pytest.raises(SchemaError, match=r"^f\.toml: a\.b: must be in 0\.\.2 \(got 3\)$"):
        sub.get("b", int, check=lambda v: 0 <= v <= 2, msg="must be in 0..2")
    with pytest.raises(SchemaError, match=r"^f\.toml: a\.c: required key is missing$"):
        Table({}, "a", "f.toml", ("c",)).get("c", int)
    with pytest.raises(SchemaError, match=r"^f\.toml: a: expected a table, got int$"):
        Table(3, "a", "f.toml", ())
    with pytest.raises(SchemaError, match=r"^f\.toml: v: every component must be finite"):
        Table({"v": [0.0, float("nan"), 1.0]}, "", "f.toml", ("v",)).vector("v", 3)
    with pytest.raises(SchemaError, match=r"^f\.toml: v: expected 3 numbers"):
        Table({"v": [0.0, 1.0]}, "", "f.toml", ("v",)).vector("v", 3)
    check_shape({"a": [[1, 2]]}, "f.toml")  # a small document passes


def test_dataclass_from_table_types_come_from_the_defaults():
    import dataclasses

    @dataclasses.dataclass(frozen=True)
    class Inner:
        rate: float = 1.0

    @dataclasses.dataclass(frozen=True)
    class Outer:
        n: int = 1
        flag: bool = False
        widths: tuple[int, ...] = (64, 64)
        pairs: tuple[tuple[float, float], ...] = ((1.0, 1.0),)
        names: tuple[str, ...] = ("a",)
        inner: Inner = dataclasses.field(default_factory=Inner)

        def __post_init__(self) -> None:
            if self.n > 5:
                raise ValueError("n must be at most 5")

    def load(data):
        return dataclass_from_table(Outer(), Table(data, "", "f.toml", tuple(f.name for f in dataclasses.fields(Outer))))

    got = load({"n": 2, "flag": True, "widths": [8], "pairs": [[2, 3.5]], "names": ["x"], "inner": {"rate": 2}})
    assert got == Outer(2, True, (8,), ((2, 3.5),), ("x",), Inner(2.0))
    for data, needle in [
        ({"n": 1.5}, "f.toml: n: expected int, got float 1.5"),
        ({"flag": 1}, "f.toml: flag: expected bool, got int 1"),
        ({"widths": ["a"]}, "f.toml: widths: item 0 must be an integer, got 'a'"),
        ({"pairs": [[1.0, float("inf")]]}, "f.toml: pairs: item 0 must be finite"),
        ({"names": [1]}, "f.toml: names: item 0 must be a string, got 1"),
        ({"inner": {"rat": 1.0}}, "f.toml: inner.rat: unknown key (did you mean 'rate'?)"),
        ({"inner": {"rate": float("nan")}}, "f.toml: inner.rate: must be finite"),
        ({"n": 9}, "f.toml: n must be at most 5"),
    ]:
        with pytest.raises(SchemaError) as exc:
            load(data)
        assert needle in str(exc.value), (data, str(exc.value))


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ('algo = "ppo"', "algo: must be 'ddpg' or 'td3' (got 'ppo')"),
        ("gamma = 1.5", "gamma: must be in 0..1 (got 1.5)"),
        ("timesteps = 0", "timesteps: must be in 1..1e9 (got 0)"),
        ("net_arch = [64, 0]", "net_arch: must be 1..16 layer widths in 1..4096"),
        ("[env]\naxis = 5", "env.axis: must be 0 (roll), 1 (pitch) or -1"),
        ('[env]\nobservation = "all"', "env.observation: must be one of command_error"),
        ("[env]\nsweep_probability = 2.0", "env.sweep_probability: must be in 0..1 (got 2.0)"),
        ("[env]\nb_bounds = [20.0, 12.0]", "env: b_bounds must satisfy 0 < low <= high"),  # EnvConfig's own check
        ("[env]\npayloads = [[1.0]]\n", "env.payloads: item 0 must be an array of 2 numbers, got [1.0]"),
    ],
)
def test_training_ranges_and_choices_name_the_key(tmp_path, text, needle):
    f = tmp_path / "t.toml"
    f.write_text(text + "\n")
    with pytest.raises(TrainConfigError) as exc:
        load_train_config(f)
    assert str(exc.value).startswith(f"{f}: ") and needle in str(exc.value), str(exc.value)
