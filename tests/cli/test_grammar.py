"""`nsl NOUN VERB`: the grammar, the one registration rule, `--json PATH|-` and `--scenario`."""

from __future__ import annotations

import json
import types

import pytest
import typer
from nsl_cli.main import app, register_nouns
from nsl_cli.options import parse_scenarios
from typer.testing import CliRunner

runner = CliRunner()

GRAMMAR = {
    "stage": {"run", "host"}, "stack": {"up", "demo", "router", "show"}, "ground": {"view"}, "site": {"assess", "why", "why-not"},
    "mission": {"set", "hold", "resume", "abort", "show", "console"},
    "scallop": {"run"}, "rules": {"check", "test", "eval", "stats", "prompt", "import", "deploy"},
    "pssg": {"build", "render"}, "sim": {"render", "preview"}, "eval": {"sil", "sweep", "blame", "report"},
    "bench": {"run"}, "model": {"train", "export"}, "replay": {"record", "run"},
}
STAGE_RUN = {"camera", "segmenter", "pssg", "reasoner", "ranker", "gateway"}


def _verbs(group: typer.Typer) -> set[str]:
    return {c.name for c in group.registered_commands} | {g.name for g in group.registered_groups}


def test_every_command_is_noun_verb():
    assert not app.registered_commands  # nothing hangs off the root but nouns
    nouns = {g.name: g.typer_instance for g in app.registered_groups}
    assert set(GRAMMAR) <= set(nouns)  # other helpers may add nouns (e.g. `secure`)
    for noun, group in nouns.items():
        assert _verbs(group), f"nsl {noun} has no verbs"
        if noun in GRAMMAR:
            assert _verbs(group) == GRAMMAR[noun], noun
    run = next(g.typer_instance for g in nouns["stage"].registered_groups if g.name == "run")
    assert _verbs(run) == STAGE_RUN


def test_help_shows_the_grammar():
    res = runner.invoke(app, ["--help"])
    assert res.exit_code == 0
    assert "nsl NOUN VERB" in res.stdout and "--json PATH" in res.stdout and "--scenario SUITE[:SEL]" in res.stdout
    for noun in GRAMMAR:
        assert noun in res.stdout
        assert runner.invoke(app, [noun, "--help"]).exit_code == 0


@pytest.mark.parametrize("old", [["assess"], ["reason"], ["up"], ["run", "pssg"], ["gateway"], ["demo"], ["train", "segmenter"]])
def test_old_command_names_are_gone(old):
    res = runner.invoke(app, [*old, "--help"])
    assert res.exit_code == 2 and "No such command" in res.output


def test_registration_refuses_a_module_that_adds_a_bare_command():
    root = typer.Typer()

    def good(r: typer.Typer) -> None:
        g = typer.Typer()
        g.command("verb")(lambda: None)
        r.add_typer(g, name="noun")

    def bare(r: typer.Typer) -> None:
        r.command("verb")(lambda: None)

    register_nouns(root, [types.SimpleNamespace(__name__="good", register=good)])
    with pytest.raises(RuntimeError, match="bare.register must add one `nsl NOUN` group"):
        register_nouns(root, [types.SimpleNamespace(__name__="bare", register=bare)])


def test_json_dash_is_stdout_and_only_json(tmp_path):
    prog = tmp_path / "p.scl"
    prog.write_text("rel edge = {(1, 2), (2, 3)}\nrel path(a, b) = edge(a, b) or (path(a, c) and edge(c, b))\n")
    res = runner.invoke(app, ["scallop", "run", str(prog), "--provenance", "unit", "--json", "-"])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)  # nothing but the document on stdout
    assert sorted(tuple(r["tuple"]) for r in doc["relations"]["path"]) == [(1, 2), (1, 3), (2, 3)]
    out = tmp_path / "r.json"
    res = runner.invoke(app, ["scallop", "run", str(prog), "--provenance", "unit", "--json", str(out)])
    assert res.exit_code == 0 and "path: {" in res.stdout and json.loads(out.read_text()) == doc
    res = runner.invoke(app, ["scallop", "run", str(prog), "--json", str(tmp_path / "no" / "r.json")])
    assert res.exit_code == 2 and "does not exist" in res.stderr


@pytest.mark.parametrize(("text", "single", "expect"), [
    ("sil", False, ("sil", None)),
    ("sil:7", True, ("sil", (7,))),
    ("sil:0-3", False, ("sil", (0, 1, 2, 3))),
    ("val:3,5,10-11,5", False, ("val", (3, 5, 10, 11))),  # order kept, repeats dropped
    ("train:100000", True, ("train", (100000,))),  # train is unbounded
    ("nope", False, "unknown suite 'nope'"),
    ("sil:72", False, "index 72 is outside suite 'sil' (valid: 0..71)"),
    ("sil:a", False, "'a' is not an index or a range A-B"),
    ("sil:5-2", False, "range '5-2' runs backwards"),
    ("sil:-3", False, "'-3' is not an index"),
    ("sil:0-999999", False, "more than 100000 scenarios"),
    (":3", False, "must be SUITE[:SEL]"),
    ("sil", True, "must name one scenario"),
    ("sil:1,2", True, "must name one scenario"),
])
def test_scenario_selector(capsys, text, single, expect):
    if isinstance(expect, tuple):
        sel = parse_scenarios(text, single=single)
        assert (sel.suite, sel.indices) == expect
        return
    with pytest.raises(typer.Exit) as exc:
        parse_scenarios(text, single=single)
    assert exc.value.exit_code == 2 and expect in capsys.readouterr().err


def test_stack_show_prints_the_definition_and_refuses_a_bad_one(tmp_path):
    res = runner.invoke(app, ["stack", "show", "--vehicle", "uav9"])
    assert res.exit_code == 0
    assert "nsl/uav9/camera/frame (queue 1)" in res.stdout and "requires alive: segmenter, pssg, reasoner" in res.stdout
    bad = tmp_path / "flow.yaml"
    bad.write_text("version: 1\nlauncher: [x]\nstages:\n  - name: camera\n    run: [c]\n    outputs: [frames]\n")
    res = runner.invoke(app, ["stack", "show", "--definition", str(bad)])
    assert res.exit_code == 2 and f"{bad}:6: stages[0].outputs[0]: 'frames' is not the name of a key" in res.stderr


def test_stack_up_names_an_unknown_stage():
    res = runner.invoke(app, ["stack", "up", "--only", "lidar"])
    assert res.exit_code == 2 and "--only lidar: no such stage; known: router, ground, gateway" in res.stderr
