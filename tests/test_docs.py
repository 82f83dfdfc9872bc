"""The documentation: the generated configuration reference matches the schema, every schema key
is documented, no page points outside the repository, and every relative link resolves."""

import pathlib
import re

import pytest

from jaxadmm.app import config, config_docs

ROOT = pathlib.Path(__file__).resolve().parents[1]
CONFIG_DOC = ROOT / "docs" / "configuration.md"
PAGES = sorted([ROOT / "README.md", *(ROOT / "docs").rglob("*.md")])
# places and files that are not part of this repository
OUTSIDE = ("../shared", "shared/reference", "benchmark_problems.md", "measured_facts.md")
# [text](target) and ![alt](target), with an optional "title"; not inside inline code
LINK = re.compile(r"!?\[[^\]]*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")
CODE_SPAN = re.compile(r"`[^`\n]*`")
FENCE = re.compile(r"^(```|~~~).*?^\1", re.S | re.M)


def page_id(path):
    return str(path.relative_to(ROOT))


def anchors(path):
    """GitHub's heading anchors of a markdown page: lower case, punctuation dropped, spaces
    to hyphens."""
    text = FENCE.sub("", path.read_text(encoding="utf-8"))
    heads = re.findall(r"^#{1,6}\s+(.+?)\s*#*\s*$", text, re.M)
    return {re.sub(r"[^\w\- ]", "", h.strip().lower()).replace(" ", "-") for h in heads}


def test_configuration_doc_is_generated_from_the_schema():
    assert CONFIG_DOC.exists(), f"{CONFIG_DOC} is missing; run `{config_docs.COMMAND}`"
    current = CONFIG_DOC.read_text(encoding="utf-8")
    assert current == config_docs.render(), (
        f"docs/configuration.md differs from the schema; regenerate it with "
        f"`{config_docs.COMMAND}` (or `python -m jaxadmm.app.config_docs > docs/configuration.md`)"
    )


def test_every_schema_key_is_documented():
    text = CONFIG_DOC.read_text(encoding="utf-8") if CONFIG_DOC.exists() else ""
    rendered = config_docs.render()
    for section, fields in config.SCHEMA.items():
        assert f"## {section}\n" in rendered, section
        assert f"## {section}\n" in text, f"[{section}] missing; run `{config_docs.COMMAND}`"
        for key in fields:
            row = f"| `{key}` |"
            assert row in rendered, f"{section}.{key}"
            assert row in text, f"{section}.{key} missing; run `{config_docs.COMMAND}`"


def test_render_follows_the_schema_at_run_time(monkeypatch):
    """A key added to the schema appears without editing the generator."""
    probe = config.Field("float", 0.5, low=0.0, strict=True, doc="probe | key")
    schema = {s: dict(f) for s, f in config.SCHEMA.items()}
    schema["solver"]["docs_probe"] = probe
    schema["docs_probe_section"] = {"flag": config.Field("bool", True)}
    monkeypatch.setattr(config, "SCHEMA", schema)
    text = config_docs.render()
    assert "| `docs_probe` | number | `0.5` | > 0 | probe \\| key |" in text
    assert "## docs_probe_section\n" in text and "| `flag` | boolean | `true` |" in text


@pytest.mark.parametrize("page", PAGES, ids=page_id)
def test_no_paths_outside_the_repository(page):
    text = page.read_text(encoding="utf-8")
    for bad in OUTSIDE:
        assert bad not in text, f"{page_id(page)} mentions {bad!r}, which is not in this repository"


@pytest.mark.parametrize("page", PAGES, ids=page_id)
def test_relative_links_resolve(page):
    text = CODE_SPAN.sub("", FENCE.sub("", page.read_text(encoding="utf-8")))
    broken = []
    for target in LINK.findall(text):
        if re.match(r"^[a-z][a-z0-9+.-]*:", target, re.I):
            continue  # http:, https:, mailto:
        file, _, anchor = target.partition("#")
        path = (page.parent / file).resolve() if file else page
        if not path.exists() or ROOT not in (path, *path.parents):
            broken.append(target)
        elif anchor and path.suffix == ".md" and anchor not in anchors(path):
            broken.append(target)
    assert not broken, f"{page_id(page)}: links to missing files or headings: {broken}"


def test_link_checker_sees_a_broken_link(tmp_path):
    """The link pattern finds links and images, and headings give GitHub's anchors (a checker
    that finds nothing proves nothing)."""
    sample = 'see [a](docs/a.md#x), ![i](img/p.png "t") and [web](https://x.org) `[c](no.md)`'
    found = LINK.findall(CODE_SPAN.sub("", sample))
    assert found == ["docs/a.md#x", "img/p.png", "https://x.org"]
    page = tmp_path / "p.md"
    page.write_text("# Title\n\n## The R19 problems\n\n```\n# not a heading\n```\n")
    assert anchors(page) == {"title", "the-r19-problems"}
