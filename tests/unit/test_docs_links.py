"""The docs name no place outside the repository, every relative link in them reaches a file
(and a heading, when it names one), and every runnable mark marks a shell block.

The same markdown reader (``tests/markdown_docs.py``) feeds ``tests/e2e/test_docs.py``, which
runs the marked blocks; its rules are pinned here on small documents of known content.
"""

from pathlib import Path

import pytest

from tests.markdown_docs import (
    REPO_ROOT,
    DocFormatError,
    anchor,
    anchors,
    doc_files,
    is_local,
    links,
    markdown_files,
    outside_paths,
    runnable_blocks,
)


def test_no_markdown_file_names_a_path_outside_the_repository() -> None:
    files = markdown_files()
    assert Path("README.md") in files and Path("docs/README.md") in files, files
    problems = [problem for path in files for problem in outside_paths(path)]
    assert not problems, "paths outside the repository:\n" + "\n".join(problems)


def test_every_relative_link_reaches_a_file_and_its_heading() -> None:
    problems = []
    checked = 0
    for path in markdown_files():
        for link in links(path):
            if not is_local(link.target):
                continue
            checked += 1
            file_part, _, heading = link.target.partition("#")
            target = (
                (REPO_ROOT / path.parent / file_part).resolve() if file_part else (REPO_ROOT / path)
            )
            where = f"{path}:{link.line}: {link.target}"
            if not target.is_relative_to(REPO_ROOT):
                problems.append(f"{where}: leaves the repository")
            elif not target.exists():
                problems.append(f"{where}: {target.relative_to(REPO_ROOT)} does not exist")
            elif heading and target.suffix == ".md":
                known = anchors(target.relative_to(REPO_ROOT))
                if heading not in known:
                    problems.append(f"{where}: no heading with anchor #{heading}")
    assert not problems, "broken links:\n" + "\n".join(problems)
    assert checked >= 20, f"only {checked} relative links found: is the link reader broken?"


def test_every_runnable_mark_marks_a_shell_block_and_the_readme_has_its_tour() -> None:
    blocks = {path: runnable_blocks(path) for path in doc_files()}
    assert len(blocks[Path("README.md")]) >= 3, "the README's tour has no runnable blocks"
    for block in (block for found in blocks.values() for block in found):
        assert block.text.strip(), f"{block.where}: an empty runnable block"


def write(root: Path, text: str, name: str = "page.md") -> Path:
    (root / name).parent.mkdir(parents=True, exist_ok=True)
    (root / name).write_text(text, encoding="utf-8")
    return Path(name)


def test_runnable_blocks_are_found_with_their_first_line_and_marks_in_code_are_text(
    tmp_path: Path,
) -> None:
    page = write(
        tmp_path,
        "# Page\n"  # 1
        "<!-- runnable -->\n"  # 2
        "```sh\n"  # 3
        "gcs params get SMC_PIT_K\n"  # 4
        "gcs params set SMC_PIT_K 8.2\n"  # 5
        "```\n"  # 6
        "````markdown\n"  # 7: a doc showing the convention
        "<!-- runnable -->\n"  # 8
        "```sh\n"  # 9
        "not run\n"  # 10
        "```\n"  # 11
        "````\n"  # 12
        "```sh\n"  # 13: not marked
        "make run\n"  # 14
        "```\n",  # 15
    )
    (block,) = runnable_blocks(page, tmp_path)
    assert block.where == "page.md:4", block
    assert block.text == "gcs params get SMC_PIT_K\ngcs params set SMC_PIT_K 8.2"


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("<!-- runnable -->\n\n```sh\nls\n```\n", "page.md:1: <!-- runnable --> must be"),
        ("<!-- runnable -->\n```python\nx = 1\n```\n", "page.md:1: <!-- runnable --> must be"),
        ("<!-- runnable -->\n```sh\nls\n", "page.md:2: the ```sh block never closes"),
    ],
)
def test_a_mark_without_its_block_names_the_line(tmp_path: Path, text: str, message: str) -> None:
    with pytest.raises(DocFormatError, match=message.replace("`", "\\`")):
        runnable_blocks(write(tmp_path, text), tmp_path)


@pytest.mark.parametrize(
    ("name", "text"),
    [
        ("README.md", "the seed in /an/absolute/path.txt"),
        ("README.md", "see ../outside/README.md"),
        ("docs/page.md", "see [it](../../outside/README.md)"),
        ("README.md", "kept in ~/a/home/folder"),
        ("README.md", "[paper](/an/absolute/paper.pdf)"),
        ("docs/page.md", "`cat /an/absolute/file`"),
    ],
)
def test_a_path_outside_the_repository_is_found(tmp_path: Path, name: str, text: str) -> None:
    assert outside_paths(write(tmp_path, text + "\n", name), tmp_path), text


@pytest.mark.parametrize(
    ("name", "text"),
    [
        ("README.md", "speeds in m/s and N·m/(rad·s), 400/1200 Hz, UDP/TCP"),
        ("README.md", "keys `.../fc/motors` and `fcsim/v1/<vehicle>/plant/state`"),
        ("README.md", "`--zenoh-listen tcp/127.0.0.1:7447`, `udpin://127.0.0.1:14540`"),
        ("README.md", "doi:10.1515/amcs-2015-0042, https://doi.org/10.1515/amcs-2015-0042"),
        ("docs/page.md", "the [parameters](../params/PARAMETERS.md), [home](../README.md)"),
        ("README.md", "see docs/architecture.md and params/table2-cascaded.parm"),
    ],
)
def test_repository_paths_units_keys_and_urls_pass(tmp_path: Path, name: str, text: str) -> None:
    found = outside_paths(write(tmp_path, text + "\n", name), tmp_path)
    assert not found, found


def test_links_outside_code_and_github_anchors(tmp_path: Path) -> None:
    page = write(
        tmp_path,
        "## Logs on the ground station: download, tlogs, plots\n"
        "## The `gcs` CLI\n"
        "## The `gcs` CLI\n"
        'A [link](other.md#the-gcs-cli) and ![an image](figure.png "title"),\n'
        "`[not a link](code.md)`, [a site](https://example.org) [here](#logs).\n"
        "```\n[in a fence](fenced.md)\n```\n",
    )
    assert [link.target for link in links(page, tmp_path)] == [
        "other.md#the-gcs-cli",
        "figure.png",
        "https://example.org",
        "#logs",
    ]
    assert anchors(page, tmp_path) == {
        "logs-on-the-ground-station-download-tlogs-plots",
        "the-gcs-cli",
        "the-gcs-cli-1",
    }
    assert anchor("Where this differs from the paper, and why") == (
        "where-this-differs-from-the-paper-and-why"
    )
    assert [is_local(t) for t in ("a.md", "#x", "https://x.org", "mailto:a@b")] == [
        True,
        False,
        False,
        False,
    ]
