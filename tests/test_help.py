"""Every command's --help: a whole first sentence (not its docstring's first line cut short),
help for every option, and the default of every option that has one."""
from __future__ import annotations

import argparse
import importlib

import pytest

COMMANDS = ["evolution.trial", "evolution.replay", "benchmarks.ablate", "benchmarks.speed.contact_cost",
            "benchmarks.validation.fidelity", "benchmarks.analysis.findings", "benchmarks.speed.gpu_check", "benchmarks.harness.publish",
            "benchmarks.validation.reference", "benchmarks.speed.scope_speed", "benchmarks.harness.study", "benchmarks.speed.throughput",
            "benchmarks.speed.torch_throughput", "benchmarks.speed.trial_speed", "benchmarks.validation.urdf_fuzz", "dynamics.robot",
            "benchmarks.speed.cma_cost", "benchmarks.speed.fingerprint", "benchmarks.newcomer", "benchmarks.analysis.trials"]


def _help(module: str, monkeypatch, capsys) -> tuple:
    """(the help text, the parser, its actions) of `python -m module --help`."""
    added = []
    add_argument = argparse.ArgumentParser.add_argument

    def recording(self, *args, **kwargs):
        action = add_argument(self, *args, **kwargs)
        added.append((self, action))
        return action

    monkeypatch.setattr(argparse.ArgumentParser, "add_argument", recording)
    with pytest.raises(SystemExit) as stop:
        importlib.import_module(module).main(["--help"])
    assert stop.value.code == 0
    parser = added[0][0]
    return capsys.readouterr().out, parser, [action for _, action in added]


def _squeezed(text: str) -> str:   # argparse wraps lines, even inside a word with a hyphen
    return "".join(text.split())


@pytest.mark.parametrize("module", COMMANDS)
def test_help_shows_a_whole_sentence_and_every_default(module, monkeypatch, capsys):
    text, parser, actions = _help(module, monkeypatch, capsys)
    description = parser.description.strip()
    assert description.endswith("."), f"{module}: description stops mid-sentence: {description!r}"
    assert description.count("`") % 2 == 0 and description.count("(") == description.count(")"), description
    for action in actions:
        name = "/".join(action.option_strings) or action.dest
        assert action.help and action.help.strip(), f"{module} {name}: no help"
        if action.default in (None, False, [], argparse.SUPPRESS) or action.required:
            continue
        assert _squeezed(f"(default: {action.default})") in _squeezed(text), f"{module} {name}: default not shown"


def test_trial_help_names_the_generations_and_population_defaults(monkeypatch, capsys):
    """`python -m evolution.trial --help` names the 5,000 generations and the population of 100."""
    text, _, _ = _help("evolution.trial", monkeypatch, capsys)
    assert "(default: 5000)" in " ".join(text.split()) and "(default: 100)" in " ".join(text.split())
