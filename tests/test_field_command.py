"""`fluidswarm field`: --plot writes the figure, --sample round-trips a CSV."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pytest
from field_helpers import SCENARIOS, ShippedField

from fluidswarm.orchestrator.commands import field as command

FIG2 = SCENARIOS / "fig2_field.toml"


def _run(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="fluidswarm field")
    command.configure(parser)
    return command.main(parser.parse_args(argv))


def _sample(cache: Path, src: Path, dst: Path) -> list[str]:
    return [str(FIG2), "--cache-dir", str(cache), "--sample", str(src), "--out", str(dst)]


@pytest.fixture(scope="module")
def cache(field_cache: Path, shipped_field: ShippedField) -> Path:
    shipped_field("fig2_field")  # solved once, then loaded
    return field_cache


def test_plot_writes_a_png(tmp_path: Path, cache: Path) -> None:
    out = tmp_path / "fig2.png"
    assert _run([str(FIG2), "--cache-dir", str(cache), "--plot", str(out)]) == 0
    data = out.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    width, height = int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")
    assert width > 500 and height > 500


def test_sample_round_trip(tmp_path: Path, cache: Path, shipped_field: ShippedField) -> None:
    xy = np.random.default_rng(4).uniform(-2, 42, (500, 2))
    src, dst = tmp_path / "in.csv", tmp_path / "out.csv"
    src.write_text("x,y\n" + "".join(f"{x:.17g},{y:.17g}\n" for x, y in xy))
    assert _run(_sample(cache, src, dst)) == 0

    lines = dst.read_text().splitlines()
    assert lines[0] == "x,y,V,Ex,Ey,region"
    table = np.loadtxt(dst, delimiter=",", skiprows=1)
    v, e, region = shipped_field("fig2_field").sample(xy)
    assert np.array_equal(table[:, :2], xy)
    assert np.array_equal(table[:, 2], v)
    assert np.array_equal(table[:, 3:5], e)
    assert np.array_equal(table[:, 5], region)


def test_columns_are_found_by_name(tmp_path: Path, cache: Path) -> None:
    src, dst = tmp_path / "in.csv", tmp_path / "out.csv"
    src.write_text("id, Y ,X\n7,20,5\n8,24.5,30\n")
    assert _run(_sample(cache, src, dst)) == 0
    table = np.loadtxt(dst, delimiter=",", skiprows=1)
    assert table[:, :2].tolist() == [[5.0, 20.0], [30.0, 24.5]]
    assert table[:, 5].tolist() == [0, 1]


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("x,y\n1,2\n1,abc\n", "in.csv:3: x and y must be numbers"),
        ("x,y\n1,2\n3\n", "in.csv:3: expected 2 columns"),
        ("x,y\n1,2\n\n4,nan\n", "in.csv:4: x and y must be finite"),
        ("a,b\n1,2\n", "in.csv:1: the header must name columns x and y"),
        ("", "in.csv:1: empty file"),
    ],
)
def test_a_bad_csv_is_refused_naming_the_line(
    tmp_path: Path, cache: Path, capsys: pytest.CaptureFixture[str], text: str, message: str
) -> None:
    src, dst = tmp_path / "in.csv", tmp_path / "out.csv"
    src.write_text(text)
    assert _run(_sample(cache, src, dst)) == 2
    assert message in capsys.readouterr().err
    assert not dst.exists()


def test_sample_needs_out(cache: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert _run([str(FIG2), "--cache-dir", str(cache), "--sample", "in.csv"]) == 2
    assert "--out" in capsys.readouterr().err


def test_overrides_reach_the_solver(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    args = [str(FIG2), "--cache-dir", str(tmp_path), "--set", "field.order=1"]
    assert _run(args) == 0
    assert "P1 dofs" in capsys.readouterr().out
