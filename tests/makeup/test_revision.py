"""mkdata.makeup.revision: the digest a dataset records of the extraction code."""

from __future__ import annotations

from dataclasses import fields, replace

from mkdata.makeup import prior_extractor
from mkdata.makeup.prior_extractor import PriorExtractorSettings
from mkdata.makeup.revision import extraction_revision


def test_the_revision_is_stable_and_follows_every_prior_setting():
    base = extraction_revision()
    assert len(base) == 16 and base == extraction_revision()
    assert extraction_revision(PriorExtractorSettings()) == base
    seen = {base}
    for field in fields(PriorExtractorSettings):
        value = getattr(PriorExtractorSettings(), field.name)
        other = (not value) if isinstance(value, bool) else value + 1
        moved = extraction_revision(replace(PriorExtractorSettings(), **{field.name: other}))
        assert moved not in seen, field.name
        seen.add(moved)


def test_the_revision_follows_the_region_tables_and_the_shipped_colours(monkeypatch, tmp_path):
    import mkdata.makeup.natural_colours as natural

    base = extraction_revision()
    monkeypatch.setitem(prior_extractor.REGION_COVERAGE, "lips", 0.5)
    assert extraction_revision() != base
    monkeypatch.undo()
    assert extraction_revision() == base
    copy = tmp_path / "natural-colours.json"
    copy.write_text(natural.SHIPPED_FILE.read_text().replace("mt-sample", "mt-sample "))
    monkeypatch.setattr(natural, "SHIPPED_FILE", copy)
    assert extraction_revision() != base
