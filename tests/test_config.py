"""The one configuration mechanism (stack/config.py): constraints declared on dataclass fields, one
loader, one error format `file[:line], field 'a.b': reason, got value`."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Annotated

import pytest

from stack.config import (
    ConfigError,
    Fraction,
    NonNegFloat,
    PosFloat,
    PosInt,
    check_config,
    each,
    from_dict,
    ge,
    in_range,
    load_dataclass,
    non_empty,
)


@dataclass
class Inner:
    rate_hz: PosFloat = 10.0
    share: Fraction = 0.5
    limit: Annotated[float | None, ge(0)] = None


@dataclass
class Outer:
    count: PosInt = 3
    margin: NonNegFloat = 0.0
    level: Annotated[float, in_range(0, 1, open_lo=True)] = 0.1
    sizes: Annotated[list[int], non_empty(), each(ge(1))] = field(default_factory=lambda: [4])
    inner: Inner = field(default_factory=Inner)
    low: float = 0.0
    high: float = 1.0

    def validate(self) -> None:
        if self.low > self.high:
            raise ValueError(f"low: must be <= high, got {self.low} > {self.high}")


@pytest.mark.parametrize(
    "data, field_name, reason",
    [
        ({"count": 0}, "count", "must be >= 1, got 0"),
        ({"margin": -0.5}, "margin", "must be >= 0, got -0.5"),
        ({"level": 0}, "level", "must be in (0, 1], got 0.0"),
        ({"level": 1.5}, "level", "must be in (0, 1], got 1.5"),
        ({"sizes": []}, "sizes", "must not be empty, got []"),
        ({"sizes": [4, 0]}, "sizes", "every item must be >= 1, got [4, 0]"),
        ({"inner": {"rate_hz": 0}}, "inner.rate_hz", "must be > 0, got 0.0"),
        ({"inner": {"share": 2}}, "inner.share", "must be in [0, 1], got 2.0"),
        ({"inner": {"limit": -1}}, "inner.limit", "must be >= 0, got -1.0"),
        ({"low": 2.0}, "low", "must be <= high, got 2.0 > 1.0"),
        ({"inner": {"rate_hz": "fast"}}, "inner.rate_hz", "expected a number, got 'fast'"),
        ({"cuont": 1}, "cuont", "unknown key (known: count, high, inner, level, low, margin, sizes)"),
    ],
)
def test_a_bad_value_names_the_file_the_field_and_the_reason(data, field_name, reason):
    with pytest.raises(ConfigError) as error:
        from_dict(Outer, data, file="robot.yaml")
    assert (error.value.file, error.value.field, error.value.reason) == ("robot.yaml", field_name, reason)
    assert str(error.value) == f"robot.yaml, field '{field_name}': {reason}"


def test_good_values_and_none_pass_and_defaults_are_checked_too():
    built = from_dict(Outer, {"count": 2, "sizes": [1, 2], "inner": {"limit": None, "share": 1}})
    assert built.count == 2 and built.inner == Inner(10.0, 1.0, None)
    check_config(Outer())  # the defaults satisfy their own constraints
    broken = Outer()
    broken.inner.rate_hz = -1.0
    with pytest.raises(ConfigError, match="field 'inner.rate_hz': must be > 0, got -1.0"):
        check_config(broken, file="x.yaml")


def test_the_loader_reports_the_line_free_file_error_for_yaml_and_overrides(tmp_path):
    path = tmp_path / "outer.yaml"
    path.write_text("count: 2\ninner:\n  rate_hz: 5\n")
    assert load_dataclass(Outer, path).inner.rate_hz == 5.0
    with pytest.raises(ConfigError) as error:
        load_dataclass(Outer, path, {"inner.rate_hz": -2})
    assert str(error.value) == f"{path}, field 'inner.rate_hz': must be > 0, got -2.0"
