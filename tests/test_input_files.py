"""Files a user hands in are read as editors and spreadsheets write them, or refused in one
line naming the file and the format expected (never read wrong, never an internal error)."""

from __future__ import annotations

import numpy as np
import pytest

from ocp.rolling.references import from_csv
from ocp.rolling.terrain import load_obstacles
from sphererobot.io import read_input_text

OBSTACLES = "x,y,radius\n1.0,0.2,0.1\n2.0,-0.5,0.25\n"
WAYPOINTS = "x,y\n0,0\n1,0.5\n2,0\n"


def _encodings(text: str) -> dict[str, bytes]:
    return {"utf-8": text.encode(), "utf-8 with BOM (Excel)": b"\xef\xbb\xbf" + text.encode(),
            "CRLF": text.replace("\n", "\r\n").encode(),
            "BOM and CRLF": b"\xef\xbb\xbf" + text.replace("\n", "\r\n").encode(),
            "UTF-16": text.encode("utf-16")}


@pytest.mark.parametrize("kind", list(_encodings("")))
def test_obstacles_and_waypoints__read_the_same_in_every_text_encoding(tmp_path, kind):
    obstacles = tmp_path / "o.csv"
    obstacles.write_bytes(_encodings(OBSTACLES)[kind])
    got = load_obstacles(obstacles)
    assert [(o.centre[0], o.centre[1], o.radius) for o in got] == [(1.0, 0.2, 0.1),
                                                                   (2.0, -0.5, 0.25)]
    waypoints = tmp_path / "w.csv"
    waypoints.write_bytes(_encodings(WAYPOINTS)[kind])
    path = from_csv(waypoints, speed=0.3)
    np.testing.assert_allclose(path.position(0.0), [0.0, 0.0], atol=1e-12)


@pytest.mark.parametrize(("data", "suffix"), [
    (b"\0" * 4096, ".csv"),
    (b"\x89PNG\r\n\x1a\n" + bytes(range(256)), ".csv"),
    (b"\xff\xfeabc\xd8", ".json"),  # a UTF-16 mark, then no UTF-16
    ("x;y;r\n1;2;3\n".encode("cp1252") + b"\xe9\xff", ".csv"),
])
def test_binary_or_undecodable_file__is_refused_naming_the_file_and_the_format(
        tmp_path, data, suffix):
    path = tmp_path / f"bad{suffix}"
    path.write_bytes(data)
    with pytest.raises(ValueError, match=r"'bad\.(csv|json)' is not a text file .*expected"):
        load_obstacles(path)


@pytest.mark.parametrize(("text", "match"), [
    ("some notes about the obstacles\n", "needs a header with the columns x, y, radius"),
    ("x,y,radius\n", "holds no obstacles"),
    ("", "needs a header"),
])
def test_obstacle_csv_without_obstacles__is_refused_not_planned_without_them(
        tmp_path, text, match):
    path = tmp_path / "o.csv"
    path.write_text(text)
    with pytest.raises(ValueError, match=match):
        load_obstacles(path)


def test_read_input_text__names_what_it_was_reading(tmp_path):
    with pytest.raises(ValueError, match="cannot read the log '.*missing.csv'"):
        read_input_text(tmp_path / "missing.csv", "log", "CSV")
