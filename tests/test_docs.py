"""The README is the manual a newcomer reads first and the docs/ pages hold the rest: every relative
link of README.md and docs/*.md reaches a file (and a heading, for a #anchor), every docs page is
reached from the README, and the demo's and the claims' `--update-readme` rewrite only their blocks
of the real README."""

from __future__ import annotations

import re
from pathlib import Path

from pinchbot.pipeline.demo_report import README_END, README_START, update_readme

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
PAGES = [README, *sorted((ROOT / "docs").glob("*.md"))]
LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")
FENCE = re.compile(r"^(```|~~~).*?^\1", re.S | re.M)


def _prose(path: Path) -> str:
    """The page without its fenced code blocks (a `# comment` there is no heading, a link no link)."""
    return FENCE.sub("", path.read_text())


def _anchors(path: Path) -> set[str]:
    """The #anchors GitHub makes of a page's headings: lower case, punctuation dropped, spaces to
    hyphens, a repeated one numbered."""
    seen: dict[str, int] = {}
    out = set()
    for heading in re.findall(r"^#{1,6}\s+(.+?)\s*#*\s*$", _prose(path), re.M):
        slug = re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-")
        n = seen.get(slug, 0)
        seen[slug] = n + 1
        out.add(slug if n == 0 else f"{slug}-{n}")
    return out


def _links(path: Path):
    for target in LINK.findall(_prose(path)):
        if not re.match(r"[a-z][a-z0-9+.-]*:", target):  # http:, https:, mailto: are not checked
            yield target


def test_every_relative_link_of_the_readme_and_the_docs_reaches_a_file_and_its_heading():
    broken = []
    for page in PAGES:
        for target in _links(page):
            file_part, _, anchor = target.partition("#")
            dest = (page.parent / file_part).resolve() if file_part else page
            if not dest.exists():
                broken.append(f"{page.relative_to(ROOT)}: {target} (no such file)")
            elif anchor and dest.suffix == ".md" and anchor not in _anchors(dest):
                broken.append(f"{page.relative_to(ROOT)}: {target} (no heading #{anchor})")
    assert not broken, "broken links:\n" + "\n".join(broken)


def test_every_docs_page_is_reached_from_the_readme():
    reached, todo = {README}, [README]
    while todo:
        page = todo.pop()
        for target in _links(page):
            dest = (page.parent / target.partition("#")[0]).resolve()
            if dest.suffix == ".md" and dest.exists() and dest not in reached:
                reached.add(dest)
                todo.append(dest)
    orphans = sorted(p.name for p in PAGES if p not in reached)
    assert not orphans, f"docs pages no link from README.md leads to: {orphans}"


def test_the_readme_starts_with_the_two_commands_and_stays_a_five_minute_read():
    lines = README.read_text().splitlines()
    assert lines[:5] == [
        "# PinchBot",
        "",
        "```bash",
        "bash scripts/setup.sh && .venv/bin/pinchbot demo",
        "bash scripts/setup.sh && .venv/bin/python -m pytest",
    ]
    # 150 lines of prose and commands, plus the claims block (~16 generated lines).
    assert len(lines) <= 170, f"README.md has {len(lines)} lines; move detail into a docs/ page"


def test_the_demo_rewrites_only_its_result_block_of_the_real_readme(tmp_path):
    text = README.read_text()
    assert text.count(README_START) == 1 and text.count(README_END) == 1
    head, rest = text.split(README_START)
    tail = rest.split(README_END)[1]
    copy = tmp_path / "README.md"
    copy.write_text(text)
    summary = dict(
        rows=[{"goal_cm": 10.0, "policy_episodes": 3}],
        episodes=3,
        mean_initial_cd_mm=20.0,
        mean_policy_cd_mm=8.0,
        mean_demo_cd_mm=7.0,
        fraction_of_demonstrator_improvement=0.92,
        stopped_by_gamma=3,
        at_cap=0,
        mean_policy_actions=27.0,
        mean_demo_actions=25.0,
        targets={"cd_ratio": 1.14, "actions_ratio": 1.08, "paper_goals_cd_mm": 8.0},
        table_markdown="| goal |\n|---|\n| 10 |",
    )
    update_readme(copy, summary)
    new = copy.read_text()
    assert new.startswith(head + README_START) and new.endswith(README_END + tail)
    assert "8.0 mm" in new and new != text


def test_the_claims_block_of_the_real_readme_is_the_one_the_claims_command_rewrites(tmp_path):
    from pinchbot.pipeline.experiments import CLAIMS_README_END, CLAIMS_README_START, check_claims_readme
    from pinchbot.utils.io import replace_marked_block

    text = README.read_text()
    check_claims_readme(README)  # present once, start before end, writable
    head, rest = text.split(CLAIMS_README_START)
    tail = rest.split(CLAIMS_README_END)[1]
    copy = tmp_path / "README.md"
    copy.write_text(text)
    replace_marked_block(copy, CLAIMS_README_START, CLAIMS_README_END, "new claims\n", "claims block")
    assert copy.read_text() == f"{head}{CLAIMS_README_START}\nnew claims\n{CLAIMS_README_END}{tail}"
    assert README_START in head or README_START in tail  # the demo's block is kept as it was
