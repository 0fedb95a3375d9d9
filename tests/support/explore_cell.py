"""A scenario file for `diffforce explore FILE.toml` (tests/unit/studies/test_explore_files.py and
tests/e2e/browser/test_explore_file_page.py): the shipped Panda press exported, pressing 14 N."""
import pytest

from diffforce.cli import main
from diffforce.simulation import robots

needs_robots = pytest.mark.skipif(not robots.available(), reason="the robot descriptions (example-robot-data) are not installed")
FORCE, RATE = 14.0, 6.0  # the file's force set point [N] (the shipped press: 10 N) and its rise rate [1/s]


def cell_file(path):
    """The shipped Panda press exported (`diffforce scenarios --export`), pressing 14 N instead of 10."""
    assert main(["scenarios", "--export", "panda_press_table", "--out", str(path)]) == 0
    text = path.read_text()
    assert "value = 10.0  # [N]" in text
    path.write_text(text.replace("value = 10.0  # [N]", f"value = {FORCE}  # [N]")
                    .replace('description = "Panda,', 'description = "A stronger press: Panda,'))
    return path
