"""The extraction's revision: what a sample's makeup layers depend on besides its albedo and the
extractor's own files.

A dataset records, per row, which extractor made the makeup layers (``extractor``: ``prior``, a
bare-skin subspace, a checkpoint, each with its file's hash). That says nothing of the code that
ran them: the prior's thresholds, its shipped natural colours, the constants the learned coverage
takes from the prior. :func:`extraction_revision` is a digest of those, recorded beside the
extractor (catalog column ``extraction_revision``, EXR attribute ``mkdata:extraction_revision``),
so that ``mkdata build`` re-extracts, and only re-extracts, the samples an upgrade of mkdata
extracts differently.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict

#: Raised by hand when the extraction changes in a way the settings and constants below do not
#: show (a new step, a changed formula); the digest follows it.
EXTRACTION_CODE = 1


def extraction_revision(prior_settings=None) -> str:
    """Digest (16 hex digits) of the extraction code's settings: :data:`EXTRACTION_CODE`, the
    defaults of :class:`~mkdata.makeup.prior_extractor.PriorExtractorSettings` (or
    ``prior_settings``), the prior's region tables and subspace lip-test statistics, the shipped
    natural colours (the file's bytes) and the learned coverage's inference constants."""
    from mkdata.makeup import coverage, prior_extractor
    from mkdata.makeup.natural_colours import SHIPPED_FILE

    settings = prior_settings or prior_extractor.PriorExtractorSettings()
    payload = {
        "code": EXTRACTION_CODE,
        "prior": asdict(settings),
        "region_prior": prior_extractor.REGION_PRIOR,
        "region_coverage": prior_extractor.REGION_COVERAGE,
        "colour_regions": prior_extractor.COLOUR_REGIONS,
        "subspace_lip_test": prior_extractor.SUBSPACE_LIP_TEST_STATS,
        "natural_colours": hashlib.sha256(SHIPPED_FILE.read_bytes()).hexdigest(),
        "coverage": {
            "lip_agreement": coverage.LIP_AGREEMENT,
            "subspace_regions": coverage.SUBSPACE_REGIONS,
            "subspace_components": coverage.SUBSPACE_COMPONENTS,
            "removal_eps": coverage.REMOVAL_EPS,
            "learned_colour_regions": coverage.LEARNED_COLOUR_REGIONS,
        },
    }
    text = json.dumps(payload, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]
