"""benchmarks/refine_schedules.py: the schedule strings behind docs/performance.md's table."""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

from refine_schedules import parse_schedule  # noqa: E402

from mkdata.config import load_pipeline  # noqa: E402


def test_a_schedule_becomes_the_presets_refine_settings():
    name, change = parse_schedule("r50=64x100,256x200,512x50;lr=0.01,0.01,0.003;reinit")
    assert name == "r50"
    settings = dataclasses.replace(load_pipeline("eg2023").refine, **change)
    assert settings.stages == ((64, 100), (256, 200), (512, 50))
    assert settings.stage_lr == (0.01, 0.01, 0.003)
    assert settings.reinit_albedo is True
    assert settings.iterations == 350
    _, plain = parse_schedule("eg2023=64x100,512x150")
    assert plain == {"stages": ((64, 100), (512, 150)), "stage_lr": (), "reinit_albedo": False}


@pytest.mark.parametrize(
    "text",
    ["r50", "=64x100", "r=64x100x2", "r=64xa", "r=64x100,128x50;lr=0.01", "r=64x100;reinit;lr=1"],
)
def test_a_bad_schedule_says_what_a_schedule_is(text):
    with pytest.raises(SystemExit, match="NAME=SIZExITERATIONS"):
        parse_schedule(text)
