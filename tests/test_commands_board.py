"""``rgbt board``: true-scale SVG and PNG, exit code for a bad file."""

from __future__ import annotations

import xml.etree.ElementTree as ET

import pytest
from PIL import Image

from rgbt.cli import main


def test_board_command_writes_true_scale_svg_and_png(tmp_path, capsys):
    cfg = tmp_path / "b.yaml"
    cfg.write_text("rows: 2\ncols: 3\ntag_size_m: 0.1\ntag_spacing_m: 0.02\n")
    assert main(["board", "--board", str(cfg), "--out", str(tmp_path / "print"), "--dpi", "100"]) == 0
    svg = ET.parse(tmp_path / "print.svg").getroot()
    # pattern 3*100 + 2*20 = 340 mm wide plus a 25 mm margin on each side
    assert svg.attrib["width"] == "390.000mm"
    assert len([e for e in svg.iter() if e.tag.endswith("path")]) == 6
    png = Image.open(tmp_path / "print.png")
    assert png.size[0] == pytest.approx(0.390 / 0.0254 * 100, abs=1)
    assert png.info["dpi"][0] == pytest.approx(100, abs=0.01)
    assert "print.svg" in capsys.readouterr().out


def test_board_command_bad_file_exit_code(tmp_path, capsys):
    assert main(["board", "--board", str(tmp_path / "missing.yaml"), "--out", str(tmp_path / "x")]) == 2
    assert "missing.yaml" in capsys.readouterr().err
