"""docs/method.md against the code's citations of it.

The code cites the method page as "docs/method.md section N" (also "sections 1-3",
"sections 3, 5 and 6"), by topic ("(docs/method.md, the force loop)") and by the
chapter's equation numbers "(3.x)".  Every cited section must be a numbered
heading "## N. ..." of docs/method.md, every cited topic must appear in one of
its headings, and every equation number cited in dualarm_drake/, tests/ or
README.md must appear in it.  The last test shows that the checks fail on a page
that lacks a cited section or equation.
"""

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "method.md"
THIS_FILE = Path(__file__).resolve()

# "docs/method.md section 4", "docs/method.md sections 1-3", "docs/method.md sections 3, 5 and 6",
# also across a line break inside a comment ("docs/method.md\n    # section 2").
SECTION_CITATION = re.compile(r"method\.md(?:'s)?[\s#]+sections?\s+(\d+(?:\s*(?:-|,|and)\s*\d+)*)")
# "(docs/method.md, the force loop)", "(docs/method.md, torque limits)"
TOPIC_CITATION = re.compile(r"method\.md, (?:the )?([A-Za-z][A-Za-z -]*[A-Za-z])\)")
EQUATION = re.compile(r"\(3\.([1-9]\d*)\)")  # the chapter numbers its equations from (3.1)
SECTION_HEADING = re.compile(r"^## (\d+)\. \S", re.MULTILINE)
HEADING = re.compile(r"^#{1,6} (.+)$", re.MULTILINE)


def sources(dirs=("dualarm_drake", "tests"), files=()):
    """{relative path: text} of the .py, .yaml and .md files under `dirs` and of `files` (not this file)."""
    paths = [p for d in dirs for p in sorted((ROOT / d).rglob("*")) if p.suffix in (".py", ".yaml", ".md")]
    paths += [ROOT / f for f in files]
    return {str(p.relative_to(ROOT)): p.read_text(encoding="utf-8")
            for p in paths if p.is_file() and p.resolve() != THIS_FILE}


def section_numbers(spec: str) -> list[int]:
    """'4' -> [4]; '1-3' -> [1, 2, 3]; '3, 5 and 6' -> [3, 5, 6]."""
    numbers = []
    for part in re.split(r"\s*(?:,|and)\s*", spec.strip()):
        lo, _, hi = part.partition("-")
        numbers += list(range(int(lo), int(hi or lo) + 1))
    return numbers


def cited_sections(texts: dict) -> list[tuple[str, int]]:
    return [(path, n) for path, text in texts.items()
            for m in SECTION_CITATION.finditer(text) for n in section_numbers(m.group(1))]


def cited_equations(texts: dict) -> list[tuple[str, str]]:
    return [(path, f"(3.{m.group(1)})") for path, text in texts.items() for m in EQUATION.finditer(text)]


def cited_topics(texts: dict) -> list[tuple[str, str]]:
    return [(path, m.group(1).lower()) for path, text in texts.items() for m in TOPIC_CITATION.finditer(text)]


def missing_sections(texts: dict, doc: str) -> list[tuple[str, int]]:
    present = {int(n) for n in SECTION_HEADING.findall(doc)}
    return sorted({(path, n) for path, n in cited_sections(texts) if n not in present})


def missing_equations(texts: dict, doc: str) -> list[tuple[str, str]]:
    present = {f"(3.{n})" for n in EQUATION.findall(doc)}
    return sorted({(path, eq) for path, eq in cited_equations(texts) if eq not in present})


def missing_topics(texts: dict, doc: str) -> list[tuple[str, str]]:
    headings = [h.lower() for h in HEADING.findall(doc)]
    return sorted({(path, t) for path, t in cited_topics(texts) if not any(t in h for h in headings)})


def test_sections_are_numbered_one_to_nine_in_order():
    doc = DOC.read_text(encoding="utf-8")
    assert [int(n) for n in SECTION_HEADING.findall(doc)] == list(range(1, 10))
    assert "## Notation and conventions" in doc
    assert "## 8. What the measurements corrected" in doc
    assert "/work/" not in doc  # the page stands alone: no path outside the repository


def test_the_citation_patterns_see_the_known_citations():
    texts = sources()
    sections = set(cited_sections(texts))
    # One of each form, read by eye from the code.
    assert ("dualarm_drake/math/grasp.py", 4) in sections  # "docs/method.md section 4"
    assert {("dualarm_drake/math/cooperative.py", n) for n in (1, 2, 3)} <= sections  # "sections 1-3"
    assert {("dualarm_drake/analysis/reproduce/__init__.py", n) for n in (3, 5, 6)} <= sections  # "sections 3, 5 and 6"
    assert ("tests/test_reference.py", 2) in sections  # "docs/method.md\n    # section 2"
    assert ("dualarm_drake/app/scenario.py", "force loop") in cited_topics(texts)
    equations = set(cited_equations(texts))
    assert ("dualarm_drake/systems/controller.py", "(3.40)") in equations
    assert len({n for _, n in sections}) >= 7


def test_every_cited_section_is_a_heading():
    missing = missing_sections(sources(), DOC.read_text(encoding="utf-8"))
    assert not missing, f"cited 'docs/method.md section N' without a '## N.' heading in docs/method.md: {missing}"


def test_every_cited_equation_number_appears():
    missing = missing_equations(sources(files=("README.md",)), DOC.read_text(encoding="utf-8"))
    assert not missing, f"equation numbers cited but absent from docs/method.md: {missing}"


def test_every_cited_topic_is_in_a_heading():
    missing = missing_topics(sources(), DOC.read_text(encoding="utf-8"))
    assert not missing, f"'(docs/method.md, topic)' citations without a heading naming the topic: {missing}"


def anchor(heading: str) -> str:
    """GitHub's anchor of a heading: lower case, punctuation other than '-' and '_' dropped, spaces to '-'."""
    return re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-")


def test_internal_links_resolve():
    doc = DOC.read_text(encoding="utf-8")
    anchors = {anchor(h) for h in HEADING.findall(doc)}
    links = re.findall(r"\]\(#([^)]+)\)", doc)
    assert links and not sorted(set(links) - anchors)
    assert anchor("### W, W#, V, V#".lstrip("# ")) == "w-w-v-v"


def test_the_checks_fail_on_a_page_missing_a_cited_section_or_equation():
    doc = DOC.read_text(encoding="utf-8")
    broken = re.sub(r"^## 4\. ", "## Grasp. ", doc, flags=re.MULTILINE).replace("(3.40)", "(3.4O)")
    broken = re.sub(r"^(#+ .*)force loop", r"\1force channel", broken, flags=re.MULTILINE)
    texts = sources()
    assert ("dualarm_drake/math/grasp.py", 4) in missing_sections(texts, broken)
    assert ("dualarm_drake/systems/controller.py", "(3.40)") in missing_equations(texts, broken)
    assert ("dualarm_drake/app/scenario.py", "force loop") in missing_topics(texts, broken)
    assert section_numbers("1-3") == [1, 2, 3] and section_numbers("3, 5 and 6") == [3, 5, 6]
