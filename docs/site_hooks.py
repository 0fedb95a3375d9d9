"""mkdocs hooks (mkdocs.yml): the pages link to the committed figures and the README, which live
beside docs/, not in it. The site carries them: each figure is added as a file of the site under
figures/, and the pages' links to them (../figures/...) and to the README are rewritten to what the
site holds. Nothing else is rewritten, so strict mode still fails on any other broken link."""
from pathlib import Path

from mkdocs.structure.files import File

ROOT = Path(__file__).resolve().parents[1]


def on_files(files, config):
    for path in sorted((ROOT / "figures").glob("*")):
        if path.is_file():
            files.append(File(f"figures/{path.name}", str(ROOT), config["site_dir"], config["use_directory_urls"]))
    return files


def on_page_markdown(markdown, page, config, files):
    return markdown.replace("](../figures/", "](figures/").replace("](../README.md)", "](getting-started.md)")
