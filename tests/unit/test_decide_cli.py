"""``gather3d decide`` through the installed console script (a real subprocess)."""

from __future__ import annotations

import json
import math
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

GATHER3D = shutil.which("gather3d", path=str(Path(sys.executable).parent))


def decide(stdin: bytes, *args: str, timeout_s: float = 60.0) -> subprocess.CompletedProcess[bytes]:
    assert GATHER3D is not None, "the gather3d console script is not installed next to this python"
    return subprocess.run([GATHER3D, "decide", *args], input=stdin, capture_output=True, timeout=timeout_s)


def line(points: list[list[float]], self_index: int) -> str:
    return json.dumps({"points": points, "self": self_index})


SQUARE = [[1.0, 1.0, 0.0], [-1.0, 1.0, 0.0], [-1.0, -1.0, 0.0], [1.0, -1.0, 0.0], [0.0, 0.0, -2.0]]


def test_json_output_carries_the_destination_and_the_reasons() -> None:
    out = decide((line(SQUARE, 0) + "\n" + line(SQUARE, 4) + "\n").encode())
    assert out.returncode == 0, out.stderr
    assert out.stderr == b""
    first, second = (json.loads(s) for s in out.stdout.splitlines())
    # The square is co-circular (radius sqrt 2 about the origin): V = (0, 0, sqrt 2).
    assert first["case"] == "to_cone_vertex"
    assert first["destination"] == pytest.approx([0.0, 0.0, math.sqrt(2.0)])
    assert first["circle"]["kind"] == "co_circle"
    assert first["circle"]["radius"] == pytest.approx(math.sqrt(2.0))
    assert first["top_count"] == 4
    assert first["top_height"] == 0.0
    assert len(first["on_circle"]) == 4
    assert first["cone_vertex"] == first["destination"]
    assert first["null_move"] is False
    # (0, 0, -2) is equidistant from the four corners: all four tie for ClosestPoint.
    assert second["case"] == "to_circle_from_below"
    assert len(second["candidates"]) == 4
    assert second["destination"] in second["candidates"]


def test_mec_variant_is_selectable() -> None:
    arc = [[2.0 * math.cos(a), 2.0 * math.sin(a), 1.0] for a in (0.0, 0.7, 1.4, 2.1)]
    rule = json.loads(decide((line(arc, 0) + "\n").encode()).stdout)
    mec = json.loads(decide((line(arc, 0) + "\n").encode(), "--algorithm", "gathering3d-mec").stdout)
    assert rule["circle"]["kind"] == "co_circle"
    assert mec["circle"]["kind"] == "min_enclosing"
    assert rule["destination"] != pytest.approx(mec["destination"])


def test_explain_prints_reasons_for_a_person() -> None:
    out = decide((line(SQUARE, 0) + "\n" + line([[0.0, 0.0, 0.0]], 0) + "\n").encode(), "--explain")
    assert out.returncode == 0, out.stderr
    text = out.stdout.decode()
    assert "line 1:" in text
    assert "circle of co-circularity" in text
    assert "45-degree cone" in text
    assert "line 2:" in text
    assert "stays where it is (null move)" in text
    with pytest.raises(json.JSONDecodeError):
        json.loads(text.splitlines()[1])


def test_explain_names_the_tie_and_the_inside_robot() -> None:
    # MEC variant on (-2,0), (2,0), (0,0.5): the apex is inside S and tied between the ends.
    obtuse = [[-2.0, 0.0, 0.0], [2.0, 0.0, 0.0], [0.0, 0.5, 0.0]]
    out = decide((line(obtuse, 2) + "\n").encode(), "--explain", "--algorithm", "gathering3d-mec")
    text = out.stdout.decode()
    assert "S is the minimum enclosing circle: centre (0, 0, 0), radius 2" in text
    assert "the robot is inside S" in text
    assert "2 candidates tied for ClosestPoint" in text
    assert "case to_circle_from_inside: the robot moves to (-2, 0, 0)" in text


BAD_LINES: list[tuple[bytes, str]] = [
    (b'{"points": [[0, 0, 0]], "self": 0', "malformed JSON"),
    (b"[1, 2, 3]", "expected an object"),
    (b'{"points": [[0, 0, 0]]}', "missing field 'self'"),
    (b'{"points": [], "self": 0}', "non-empty list"),
    (b'{"points": [[0, 0]], "self": 0}', "points[0] must be [x, y, z]"),
    (b'{"points": [[0, 0, "a"]], "self": 0}', "must hold numbers"),
    (b'{"points": [[0, 0, true]], "self": 0}', "must hold numbers"),
    (b'{"points": [[0, NaN, 0]], "self": 0}', "non-finite"),
    (b'{"points": [[0, 0, Infinity]], "self": 0}', "non-finite"),
    (b'{"points": [[0, 0, 1e999]], "self": 0}', "non-finite"),
    (b'{"points": [[0, 0, 1' + b"0" * 400 + b"]], " + b'"self": 0}', "too large for a float"),
    (b'{"points": [[0, 0, 0]], "self": 1}', "'self' is 1 but there are 1 points"),
    (b'{"points": [[0, 0, 0]], "self": -1}', "'self' is -1"),
    (b'{"points": [[0, 0, 0]], "self": 0.5}', "'self' must be an integer"),
    (b"\xff\xfe not utf-8", "not UTF-8"),
    (b"[" * 100_000, "nested too deeply"),
]


def test_every_bad_line_gets_a_one_line_error_naming_it() -> None:
    good = line(SQUARE, 1).encode()
    # good, bad, good, bad, ...: outputs stay aligned with inputs, nothing is lost.
    stdin = b"".join(good + b"\n" + bad + b"\n" for bad, _ in BAD_LINES)
    out = decide(stdin)
    assert out.returncode == 1
    assert b"Traceback" not in out.stderr
    errors = out.stderr.decode().splitlines()
    assert len(errors) == len(BAD_LINES)
    answers = out.stdout.decode().splitlines()
    assert len(answers) == 2 * len(BAD_LINES)
    for k, (_, reason) in enumerate(BAD_LINES):
        lineno = 2 * k + 2
        assert errors[k].startswith(f"gather3d decide: line {lineno}: "), errors[k]
        assert reason in errors[k]
        assert json.loads(answers[lineno - 1]) == {"line": lineno, "error": errors[k].split(": ", 2)[2]}
        assert json.loads(answers[lineno - 2])["case"] == "to_cone_vertex"


@pytest.mark.parametrize(("bad", "reason"), BAD_LINES[:3])
def test_a_single_bad_line_fails_the_run(bad: bytes, reason: str) -> None:
    out = decide(bad + b"\n", "--explain")
    assert out.returncode == 1
    err = out.stderr.decode()
    assert err.count("\n") == 1
    assert err.startswith("gather3d decide: line 1: ")
    assert reason in err
    assert out.stdout == b""


def test_blank_lines_are_skipped_but_counted() -> None:
    out = decide(b"\n\n" + line(SQUARE, 0).encode() + b"\n\n{bad\n")
    assert out.returncode == 1
    assert len(out.stdout.splitlines()) == 2
    assert out.stderr.decode().startswith("gather3d decide: line 5: ")


def test_a_batch_of_ten_thousand_ten_point_lines_completes() -> None:
    # The wall time of this batch is a benchmark figure (bench/bench_rule.py), not asserted here.
    rng = np.random.default_rng(42)
    snaps = [rng.normal(size=(10, 3)).round(6).tolist() for _ in range(10_000)]
    stdin = "".join(line(p, k % 10) + "\n" for k, p in enumerate(snaps)).encode()
    out = decide(stdin, timeout_s=300.0)
    assert out.returncode == 0, out.stderr[-500:]
    answers = out.stdout.splitlines()
    assert len(answers) == 10_000
    for k in (0, 4_999, 9_999):
        d = json.loads(answers[k])
        me = snaps[k][k % 10]
        assert all(math.isfinite(v) for v in d["destination"])
        assert d["destination"][2] >= me[2]


def test_a_reader_that_goes_away_stops_it_quietly(tmp_path: Path) -> None:
    # Like `gather3d decide < big.jsonl | head -1`: no traceback, SIGPIPE-like status.
    assert GATHER3D is not None
    big = tmp_path / "big.jsonl"
    big.write_text((line(SQUARE, 0) + "\n") * 20_000)
    with big.open("rb") as stdin:
        proc = subprocess.Popen(
            [GATHER3D, "decide"], stdin=stdin, stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True
        )
        try:
            assert proc.stdout is not None
            assert json.loads(proc.stdout.readline())["case"] == "to_cone_vertex"
            proc.stdout.close()
            _, err = proc.communicate(timeout=60)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    assert proc.returncode == 141
    assert b"Traceback" not in err
