from __future__ import annotations

import copy
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "configs"
PAPER_CASES = ["paper-4-agents", "paper-10-agents", "paper-5-polygons", "paper-3-line",
               "paper-3-circle"]


def raw_config(name: str) -> dict:
    return yaml.safe_load((CONFIGS / f"{name}.yaml").read_text())


@pytest.fixture
def raw4() -> dict:
    return copy.deepcopy(raw_config("paper-4-agents"))
