"""``rgbt detect``: text and JSON output, unreadable images, exit codes."""

from __future__ import annotations

import json

import numpy as np
import pytest
from helpers import TAG_BOARD as BOARD
from helpers import write_detect_images

from rgbt.cli import main


@pytest.fixture(scope="module")
def image_dir(tmp_path_factory):
    return write_detect_images(tmp_path_factory.mktemp("detect_images"))


def test_cli_text_json_and_exit_codes(image_dir, capsys):
    board = str(image_dir / "board.yaml")
    rc = main(["detect", "--board", board, str(image_dir), "--no-progress"])
    out, err = capsys.readouterr()
    assert rc == 3  # an image was skipped (issue 10: the documented "something was skipped" code)
    assert f"thermal_1.png: {len(BOARD.tag_ids)} tags (inverted polarity)" in out
    assert "blank.png: 0 tags: no board found" in out
    assert "broken.png" in err and "skipped" in err
    assert "2 image(s) read: 1 with tags, 1 without; 1 unreadable" in out

    rc = main(["detect", "--board", board, str(image_dir / "thermal_1.png"), str(image_dir / "broken.png"),
               "--json", "--no-progress"])
    out, err = capsys.readouterr()
    assert rc == 3 and "broken.png" in err
    data = json.loads(out)
    assert len(data) == 1 and data[0]["path"].endswith("thermal_1.png")
    assert data[0]["ids"] == BOARD.tag_ids.tolist() and np.asarray(data[0]["corners"]).shape == (19, 4, 2)

    rc = main(["detect", "--board", board, str(image_dir / "broken.png"), "--no-progress"])
    out, err = capsys.readouterr()
    assert rc == 2 and "none of the 1 image(s) could be read" in err

    rc = main(["detect", "--board", str(image_dir / "nope.yaml"), str(image_dir)])
    assert rc == 2 and "nope.yaml" in capsys.readouterr().err

    rc = main(["detect", "--board", board, str(image_dir / "thermal_1.png"), "--no-progress"])
    assert rc == 0 and "1 image(s) read: 1 with tags, 0 without" in capsys.readouterr().out
