"""docs/parameters.md is what the four nodes declare: regenerating it gives the committed page byte for byte,
and every declared parameter has its row with its default, range and when a set applies."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from nwm_ros import follower, node, parameter_docs, sim

ROOT = Path(__file__).resolve().parents[2]
PAGE = ROOT / parameter_docs.PAGE


@pytest.mark.declared_defaults
def test_the_page_is_generated_from_the_declarations():
    assert PAGE.read_text() == parameter_docs.render(), f"run `{parameter_docs.COMMAND}` and commit {PAGE.name}"


@pytest.mark.declared_defaults
def test_check_mode_tells_a_stale_page(tmp_path, capsys):
    stale = tmp_path / "parameters.md"
    stale.write_text(parameter_docs.render().replace("| `max_steps` |", "| `max_stepz` |"))
    assert parameter_docs.main(["--check", "--out", str(stale)]) == 1
    assert "out of date" in capsys.readouterr().err
    assert parameter_docs.main(["--out", str(stale)]) == 0
    assert parameter_docs.main(["--check", "--out", str(stale)]) == 0


def section(text: str, heading: str) -> str:
    start = text.index(f"## {heading}\n")
    end = text.find("\n## ", start + 1)
    return text[start: end if end != -1 else len(text)]


@pytest.mark.parametrize("parameters, heading, configure_time", [
    (node.PARAMETERS, "`nwm_node`", node.CONFIGURE_TIME),
    (sim.PARAMETERS, "`nwm_sim`", set()),
    (follower.PARAMETERS, "`nwm_follower`", set()),
], ids=["nwm_node", "nwm_sim", "nwm_follower"])
@pytest.mark.declared_defaults
def test_every_declared_parameter_has_its_row(parameters, heading, configure_time):
    text = section(PAGE.read_text(), heading)
    rows = {m.group(1): [c.strip() for c in m.group(0).split("|")[1:]]
            for m in re.finditer(r"^\| `(\w+)` \|.*$", text, re.MULTILINE)}
    assert list(rows) == list(parameters)
    for name, (default, descriptor) in parameters.items():
        _, written_default, written_range, when, meaning = rows[name][:5]
        assert written_default == parameter_docs.cell(default), name
        assert written_range == parameter_docs.numeric_range(descriptor), name
        assert when == ("read-only" if descriptor.read_only else
                        "configure" if name in configure_time else "at once"), name
        assert meaning == descriptor.description, name



def test_the_readme_links_the_parameter_page():
    assert "(docs/parameters.md)" in (ROOT / "README.md").read_text()
