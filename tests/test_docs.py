"""The project explains itself: its documents' links resolve inside the repository, and the code
cites its own specification, whose sections exist."""
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
SOURCES = [*ROOT.glob("src/**/*.py"), *ROOT.glob("tests/*.py"), *ROOT.glob("benchmarks/*.py"), *ROOT.glob("examples/*.py")]


def test_every_relative_link_and_image_of_the_docs_exists():
    for doc in DOCS:
        for target in re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", doc.read_text()):
            if "://" in target:
                continue
            assert (doc.parent / target).resolve().exists(), f"{doc.relative_to(ROOT)} links to missing {target}"


def test_cited_sections_of_the_specification_exist():
    spec = (ROOT / "docs" / "spec.md").read_text()
    sections = set(re.findall(r"^#{2,3} (\d+(?:\.\d+)?)\.? ", spec, flags=re.M))
    for path in SOURCES + DOCS:
        for cited in re.findall(r"spec\.md §(\d+(?:\.\d+)?)", path.read_text()):
            assert cited in sections, f"{path.relative_to(ROOT)} cites docs/spec.md §{cited}, which does not exist"


def test_nothing_points_outside_the_repository():
    for path in SOURCES + DOCS + [*ROOT.glob("tuning/*.toml"), *ROOT.glob("sweeps/*.toml")]:
        if path == Path(__file__).resolve():
            continue
        text = path.read_text()
        assert "../shared" not in text and "SPEC §" not in text, path.relative_to(ROOT)


PER_JOINT = ("SpatialArm", "JointPDGains")


@pytest.mark.slow
def test_the_specification_lists_every_parameter_as_the_code_declares_it():
    """docs/spec.md §2.5 against the parts' own declarations (fields()): name, unit and rule."""
    import diffforce as df
    spec = (ROOT / "docs" / "spec.md").read_text()
    documented = {(part, name): (unit, rule) for part, name, unit, rule in
                  re.findall(r"^\| `(\w+)` \| `(\w+)` \| ([^|]+?) \| ([^|]+?) \|", spec, flags=re.M)}
    declared = {}
    for name in df.SCENARIOS:
        scn = df.scenario(name)
        for f in df.parameter_table(scn).values():
            if f.path[0] in ("gains", "plant"):
                part = type(scn.gains if f.path[0] == "gains" else getattr(scn.plant, f.path[1])).__name__
                # a spatial arm's per-joint rows are documented once, as NAME_i (kp_qi for joint PD)
                name = re.sub(r"(_q?)\d+$", r"\1i", f.name) if part in PER_JOINT else f.name
                declared[(part, name)] = (f.unit or "-", f.rule.text if f.rule else "finite")
    assert documented == declared


def test_every_public_name_is_documented():
    import diffforce as df
    api = (ROOT / "docs" / "python.md").read_text()
    missing = [n for n in df.__all__ if not re.search(rf"`(df\.)?{n}\b", api)]
    assert not missing, f"docs/python.md does not mention {missing}"
