"""A large fleet's robot and edge lines are read by pattern, not by PyYAML's constructor: the
document is the one PyYAML builds, value for value and type for type, whatever the lines."""

from __future__ import annotations

import pytest
import yaml

from protocol.scenario import loading
from protocol.scenario.generators import GeneratorSpec, generate, scenario_yaml


def _pyyaml(text: str):
    return loading._read_yaml_document(text)


@pytest.mark.parametrize("shape", ["ring", "grid", "random-geometric"])
def test_a_generated_fleet_reads_by_pattern_as_pyyaml_reads_it(shape: str) -> None:
    text = scenario_yaml(generate(GeneratorSpec(shape, 300, obstacles=2, seed=4)))
    assert loading._bulk_runs(text) is not None          # the pattern path is taken
    assert repr(loading.read_yaml(text)) == repr(_pyyaml(text))


def _robots(values: list[str], ids: list[str] | None = None, indent: str = "  ") -> str:
    ids = ids or [f"r{k}" for k in range(len(values))]
    return "".join(f"{indent}- {{id: {rid}, pose: [{v}, 0.5, 1.0], z: [0.0, {v}]}}\n"
                   for rid, v in zip(ids, values))


TRICKY_NUMBERS = ["012", "1_000", "1e5", ".5", "+1.0", "1.5e3", "-0.0", "0x10", "1:30",
                  "0.1e-300", "123456789012345678901234567890", "-7", "0"]
TRICKY_IDS = ["yes", "No", "null", "ON", "off", "y", "N", "True", "r_1", "_a", "Y2"]


@pytest.mark.parametrize("value", TRICKY_NUMBERS)
def test_numbers_read_as_pyyaml_reads_them(value: str) -> None:
    text = "robots:\n" + _robots([value] * 70) + "leader: r0\n"
    assert repr(loading.read_yaml(text)) == repr(_pyyaml(text))


@pytest.mark.parametrize("name", TRICKY_IDS)
def test_names_read_as_pyyaml_reads_them(name: str) -> None:
    ids = [f"r{k}" for k in range(70)]
    ids[33] = name
    text = "robots:\n" + _robots(["1.0"] * 70, ids) + "graph:\n  edges:\n" + "".join(
        f"    - [{ids[k]}, {ids[k + 1]}]\n" for k in range(69))
    assert repr(loading.read_yaml(text)) == repr(_pyyaml(text))


def test_lines_in_a_block_of_text_stay_text() -> None:
    text = "notes: |\n" + _robots(["1.0"] * 70) + "robots:\n" + _robots(["2.0"] * 70)
    document = loading.read_yaml(text)
    assert repr(document) == repr(_pyyaml(text))
    assert document["notes"].count("pose") == 70


def test_a_run_nested_deeper_or_at_the_margin_is_read_as_pyyaml_reads_it() -> None:
    nested = "a:\n  b:\n" + _robots(["1.0"] * 70, indent="    ") + "  c: 1\n"
    assert repr(loading.read_yaml(nested)) == repr(_pyyaml(nested))
    margin = "a:\n" + _robots(["1.0"] * 70, indent="") + "b: 2\n"
    assert repr(loading.read_yaml(margin)) == repr(_pyyaml(margin))
    # lines of a block list where a flow list stands are no list item: an error both ways
    inside_flow = "a: [\n" + _robots(["1.0"] * 70, indent="") + "]\n"
    with pytest.raises(yaml.YAMLError):
        _pyyaml(inside_flow)
    with pytest.raises(yaml.YAMLError):
        loading.read_yaml(inside_flow)


def test_errors_after_a_run_name_the_same_line() -> None:
    text = "robots:\n" + _robots(["1.0"] * 100) + "leader: r0\nleader: r1\n"
    with pytest.raises(yaml.constructor.ConstructorError) as fast:
        loading.read_yaml(text)
    with pytest.raises(yaml.constructor.ConstructorError) as slow:
        _pyyaml(text)
    assert str(fast.value) == str(slow.value) and "line 103" in str(fast.value)
    broken = "robots:\n" + _robots(["1.0"] * 100) + "leader: [r0\n"
    with pytest.raises(yaml.YAMLError) as fast:
        loading.read_yaml(broken)
    with pytest.raises(yaml.YAMLError) as slow:
        _pyyaml(broken)
    assert str(fast.value) == str(slow.value)


def test_a_saved_scenario_reads_back_by_pattern_as_the_same_scenario() -> None:
    from orchestrator.outputs.results import scenario_text
    from protocol.scenario.parse import parse_scenario
    data = generate(GeneratorSpec("ring", 200, obstacles=2, seed=6))
    data["robots"][7]["id"] = "yes"                     # a YAML word: written quoted
    data["graph"]["edges"] = [["yes" if e == "r8" else e for e in edge]
                              for edge in data["graph"]["edges"]]
    data["leader"] = data["robots"][0]["id"]
    s = parse_scenario(data)
    text = scenario_text(s)
    assert '"yes"' in text and loading._bulk_runs(text) is not None
    assert repr(loading.read_yaml(text)) == repr(_pyyaml(text))
    assert parse_scenario(loading.read_yaml(text)) == s
