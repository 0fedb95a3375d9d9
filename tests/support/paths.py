"""Where the tests find the repository's own files, wherever a test file sits in tests/: ROOT, the
repository; DATA, tests/data (copies of the deployed controllers' declarations)."""
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
DATA = ROOT / "tests" / "data"
