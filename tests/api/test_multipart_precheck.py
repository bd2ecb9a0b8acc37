"""The raw-body row count of CSV parts (``multipart_files``), checked on bodies that httpx's own
multipart encoder writes, as a client would send them."""

from __future__ import annotations

import httpx
import pytest

from ccong.api.http.errors import ApiError
from ccong.api.http.multipart_precheck import check_multipart_tables, multipart_files
from ccong.settings import Settings


def encoded(files: dict[str, tuple[str, bytes, str]], data: dict[str, str] | None = None) -> tuple[str, bytes]:
    request = httpx.Request("POST", "http://x/", files=files, data=data)
    return request.headers["content-type"], request.read()


def test_parts_are_found_with_their_exact_payloads() -> None:
    segs = b"segment,length_m\nm,km\n1,400\n2,400\n"
    series = b"time_s,demand\n" + b"".join(b"%d,3000\r\n" % i for i in range(50))
    ctype, body = encoded({"file": ("segs.csv", segs, "text/csv"), "series": ('day 1.csv', series, "text/csv")},
                          data={"name": "I-24"})
    parts = multipart_files(ctype, body)
    assert [(f, body[a : a + len(want)], lines) for (f, _, a, lines), want in zip(parts, (segs, series), strict=True)
            ] == [("file", segs, 4), ("series", series, 51)]
    assert parts[0][1] == "segs.csv" and parts[1][1] == "day 1.csv"


def test_a_table_far_over_the_limit_is_refused_from_its_first_rows() -> None:
    settings = Settings(max_segments=200)
    table = b"segment,length_m\nm,km\n" + b"9,400\n" * 500_000
    ctype, body = encoded({"file": ("big.csv", table, "text/csv"), "series": ("s.csv", b"t\n1\n", "text/csv")})
    parts = multipart_files(ctype, body, {"file": 205})
    assert [(f, lines) for f, _, _, lines in parts] == [("file", -1)]  # the scan stopped inside it
    with pytest.raises(ApiError) as e:
        check_multipart_tables(settings, ctype, body, {"file": "segments"})
    assert e.value.field == "segments" and "big.csv has more than 205 lines" in e.value.message


def test_a_long_series_is_refused_naming_the_field() -> None:
    settings = Settings(max_steps=100)
    ok = b"time_s,demand\n" + b"".join(b"%d,3000\n" % i for i in range(100))
    ctype, body = encoded({"series": ("ok.csv", ok, "text/csv")})
    check_multipart_tables(settings, ctype, body, {"series": "steps"})
    long = ok + b"".join(b"%d,3000\n" % i for i in range(100, 106))
    ctype, body = encoded({"series": ("long.csv", long, "text/csv")})
    with pytest.raises(ApiError) as e:
        check_multipart_tables(settings, ctype, body, {"series": "steps"})
    assert e.value.status == 422 and e.value.field == "steps" and "long.csv has 107 lines" in e.value.message


def test_json_files_and_bodies_it_cannot_split_are_left_to_the_parser() -> None:
    settings = Settings(max_segments=2)
    ctype, body = encoded({"file": ("corridor.json", b"{\n" * 50, "application/json")})
    check_multipart_tables(settings, ctype, body, {"file": "segments"})
    check_multipart_tables(settings, "multipart/form-data", b"\n" * 50, {"file": "segments"})
    check_multipart_tables(settings, "multipart/form-data; boundary=zz", b"--zz\r\nbroken" + b"\n" * 50,
                                  {"file": "segments"})
