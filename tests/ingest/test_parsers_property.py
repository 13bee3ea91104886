"""Property tests of the text parsers: whatever the text, the only exception is IngestError.

Strategies mix valid lines, near-valid mutations and arbitrary text; every parser must return or
raise IngestError (never ValueError, IndexError, OverflowError ... and never hang).
"""

from __future__ import annotations

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fleetmine.core.errors import IngestError
from fleetmine.core.time import format_iso_ns
from fleetmine.ingest.euroc import parse_sensor_yaml
from fleetmine.ingest.robotcar_models import parse_model
from fleetmine.ingest.textparse import (
    parse_calib,
    parse_csv_rows,
    parse_kitti_timestamps,
    parse_oxts,
    parse_robotcar_timestamps,
)

SETTINGS = settings(max_examples=700, deadline=None, suppress_health_check=[HealthCheck.too_slow])
PATH = "/data/file.txt"

numbers = st.one_of(st.floats(allow_nan=True, allow_infinity=True).map(repr), st.integers().map(str),
                    st.sampled_from(["1e309", "-0", "nan", "inf", "1_0", "0x10", "", "1e", ".", "-"]))
junk = st.text(st.characters(codec="utf-8"), max_size=40)
tokens = st.one_of(numbers, junk, st.sampled_from([":", "::", "\t", "\r", "\x00", "\u2028", "１２"]))


def _lines(line: st.SearchStrategy[str]) -> st.SearchStrategy[str]:
    return st.lists(st.one_of(line, junk, st.just("")), max_size=12).map("\n".join)


def _run(parser, text: str) -> None:
    try:
        parser(text, PATH)
    except IngestError as err:
        assert PATH in str(err)  # names the file


calib_line = st.builds(lambda k, vs: f"{k}: {' '.join(vs)}", st.sampled_from(["P_rect_02", "S_rect_00", "calib_time",
                                                                                "K_01", "R", "T", "a b", ""]),
                       st.lists(tokens, max_size=14))
ts_line = st.one_of(st.integers(-2**40, 2**64).map(lambda n: format_iso_ns(n % (2**63))),
                    st.from_regex(r"\d{4}-\d{2}-\d{2} \d{2}:\d{2}:\d{2}(\.\d{0,12})?", fullmatch=True), junk)
oxts_line = st.lists(tokens, min_size=25, max_size=32).map(" ".join)
rc_line = st.one_of(st.tuples(st.integers(-5, 2**70), st.integers(-5, 2**40)).map(lambda t: f"{t[0]} {t[1]}"),
                    st.lists(tokens, max_size=4).map(" ".join))
csv_line = st.one_of(st.tuples(st.integers(-5, 2**70), junk).map(lambda t: f"{t[0]},{t[1]}"),
                     st.lists(tokens, max_size=8).map(",".join), st.just("#timestamp [ns],filename"))


@SETTINGS
@given(_lines(calib_line))
def test_calib_parser_raises_only_ingest_errors(text: str) -> None:
    def parse(t: str, p: str) -> None:
        calib = parse_calib(t, p)
        for key, shape in (("P_rect_02", (3, 4)), ("S_rect_00", (2,)), ("calib_time", (1,))):
            try:
                calib.matrix(key, shape)
            except IngestError:
                pass
    _run(parse, text)


@SETTINGS
@given(_lines(ts_line))
def test_kitti_timestamp_parser_raises_only_ingest_errors(text: str) -> None:
    _run(parse_kitti_timestamps, text)


@SETTINGS
@given(st.one_of(oxts_line, _lines(oxts_line)))
def test_oxts_parser_raises_only_ingest_errors(text: str) -> None:
    _run(parse_oxts, text)


@SETTINGS
@given(_lines(rc_line))
def test_robotcar_timestamp_parser_raises_only_ingest_errors(text: str) -> None:
    _run(parse_robotcar_timestamps, text)


@SETTINGS
@given(_lines(csv_line), st.sampled_from([None, 1, 6]))
def test_euroc_csv_parser_raises_only_ingest_errors(text: str, columns: int | None) -> None:
    _run(lambda t, p: parse_csv_rows(t, p, columns=columns), text)


@settings(max_examples=300, deadline=None)
@given(_lines(st.lists(tokens, max_size=5).map(" ".join)))
def test_robotcar_model_parser_raises_only_ingest_errors(text: str) -> None:
    _run(parse_model, text)


yaml_value = st.one_of(st.lists(st.one_of(st.floats(), st.integers(), st.text(max_size=3), st.booleans()), max_size=17)
                       .map(lambda v: "[" + ", ".join(map(repr, v)) + "]"), junk)


@settings(max_examples=300, deadline=None)
@given(st.dictionaries(st.sampled_from(["T_BS", "resolution", "intrinsics", "distortion_model",
                                        "distortion_coefficients", "x"]), yaml_value, max_size=6),
       st.booleans())
def test_sensor_yaml_parser_raises_only_ingest_errors(fields: dict[str, str], camera: bool) -> None:
    text = "%YAML:1.0\n" + "\n".join(f"{k}: {v}" for k, v in fields.items())
    _run(lambda t, p: parse_sensor_yaml(t, p, camera=camera), text)


def test_valid_lines_parse_exactly() -> None:
    assert parse_kitti_timestamps("2011-09-26 13:02:25.964389445\n\n2011-09-26 13:02:26.0\n", PATH) == [
        1317042145964389445, None, 1317042146000000000]
    rows = parse_robotcar_timestamps("1418381798076682 1\n\n1418381798139182 2\n", PATH)
    assert [(r.time_ns, r.name, r.line, r.chunk) for r in rows] == [
        (1418381798076682000, "1418381798076682.png", 1, 1), (1418381798139182000, "1418381798139182.png", 3, 2)]
    assert parse_csv_rows("#timestamp [ns],filename\n1403715273262142976,1403715273262142976.png\n", PATH) == [
        (1403715273262142976, ["1403715273262142976.png"], 2)]
    with pytest.raises(IngestError, match=r"line 2: '2011-13-01 00:00:00' is not a timestamp"):
        parse_kitti_timestamps("2011-09-26 13:02:25.964389445\n2011-13-01 00:00:00\n", PATH)
