"""The project explains itself: its documents' links resolve inside the repository, and the code
cites its own specification, whose sections exist."""
import re
from pathlib import Path

import numpy as np
import pytest
from paths import ROOT

DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
SOURCES = [*ROOT.glob("src/**/*.py"), *ROOT.glob("tests/**/*.py"), *ROOT.glob("benchmarks/*.py"), *ROOT.glob("examples/*.py")]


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
    from diffforce.control import laws
    for gains in laws.SPATIAL:  # every registered law, in a built-in scenario or not
        for f in gains(*(np.zeros(7) for _ in gains._fields)).fields():
            name = re.sub(r"(_q?)\d+$", r"\1i", f.name) if gains.__name__ in PER_JOINT else f.name
            declared[(gains.__name__, name)] = (f.unit or "-", f.rule.text if f.rule else "finite")
    assert documented == declared


def test_every_public_name_is_documented():
    import diffforce as df
    api = (ROOT / "docs" / "python.md").read_text()
    missing = [n for n in df.__all__ if not re.search(rf"`(df\.)?{n}\b", api)]
    assert not missing, f"docs/python.md does not mention {missing}"


# ---------------------------------------------------------------------------------------------
# Every code block runs as a reader would paste it

FENCE = re.compile(r"^```(\w*)\n(.*?)^```", re.S | re.M)


def blocks(page: Path, language: str) -> list[str]:
    return [body for lang, body in FENCE.findall(page.read_text()) if lang == language]


PYTHON_PAGES = [p for p in DOCS if blocks(p, "python")]


@pytest.mark.slow
@pytest.mark.parametrize("page", PYTHON_PAGES, ids=[p.name for p in PYTHON_PAGES])
def test_every_python_block_of_a_page_runs_in_order_in_a_fresh_interpreter(page, tmp_path):
    """A page's blocks, in order, in one fresh interpreter started in an empty folder: the first
    block is self-contained, each later one may use what the earlier ones defined."""
    import subprocess
    import sys
    script = "\n\n".join(blocks(page, "python"))
    done = subprocess.run([sys.executable, "-c", script], cwd=tmp_path, capture_output=True, text=True, timeout=900)
    assert done.returncode == 0, f"{page.name}: a code block fails:\n{done.stderr[-3000:]}"


def test_every_python_page_starts_with_a_self_contained_block():
    for page in PYTHON_PAGES:
        first = blocks(page, "python")[0]
        assert "import diffforce as df" in first, f"{page.name}: its first Python block does not import diffforce"


def test_every_documented_command_line_parses():
    """Each `diffforce ...` line of a bash block or an indented synopsis, with its options as written."""
    import shlex

    from diffforce.cli import build_parser
    parser = build_parser()
    seen = 0
    for page in DOCS:
        text = page.read_text()
        lines = [line for body in blocks(page, "bash") for line in body.splitlines()]
        # indented synopses, but not the parser's own usage lines (docs/cli.md: `[-h]`)
        lines += [line[4:] for line in text.splitlines() if line.startswith("    diffforce ") and "[-h]" not in line]
        for line in lines:
            for part in line.split("#")[0].split("&&"):
                if not re.match(r"\s*(\S*/)?diffforce\s", part):
                    continue
                if any(mark in part for mark in ("[", "|", "...")):  # a synopsis: its options must be the command's own
                    command = part.split()[1]
                    sub = parser._subparsers._group_actions[0].choices[command]
                    known = {o for a in sub._actions for o in a.option_strings}
                    unknown = set(re.findall(r"--[a-z][\w-]*", part)) - known
                    assert not unknown, f"{page.name}: `diffforce {command}` has no option {sorted(unknown)}"
                    seen += 1
                    continue
                words = shlex.split(part.strip())
                if len(words) > 1:
                    argv = [w.replace("DIR", "out").replace("NAME", "stiffness_slanted") for w in words[1:]]
                    try:
                        parser.parse_args(argv)
                    except SystemExit as exit_:
                        assert exit_.code == 0, f"{page.name}: `{part.strip()}` does not parse"
                    seen += 1
    assert seen >= 10



def test_every_benchmarked_command_line_parses():
    """The compile benchmark's commands (benchmarks/bench_compile.py), as it runs them."""
    import importlib.util

    from diffforce.cli import build_parser
    spec = importlib.util.spec_from_file_location("bench_compile", ROOT / "benchmarks" / "bench_compile.py")
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    parser = build_parser()
    for name, args in bench.COMMANDS.items():
        try:
            parser.parse_args([a.format(out="out") for a in args])
        except SystemExit as exit_:
            assert exit_.code == 0, f"bench_compile's {name!r}: `diffforce {' '.join(args)}` does not parse"

@pytest.mark.slow
def test_the_generated_regions_of_the_docs_are_current():
    """python docs/generate.py writes the CLI reference, the tuning results and every benchmark
    table from their sources; a page that differs from them is stale."""
    import subprocess
    import sys
    done = subprocess.run([sys.executable, str(ROOT / "docs" / "generate.py"), "--check"], capture_output=True, text=True)
    assert done.returncode == 0, done.stdout + done.stderr
