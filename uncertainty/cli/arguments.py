"""What the sub-commands of ``fivebar`` share on the command line: the scenario they run and their arguments."""

import argparse

from uncertainty.model import scenario as scenario_module
from uncertainty.model.scenario_file import load as load_scenario


def select_scenario(scenario_file=None, preset_name=None):
    """The scenario of a command line: a TOML file or a preset (``"paper"`` when neither is given).

    Parameters
    ----------
    scenario_file : str, optional
        Path of a scenario TOML file.
    preset_name : str, optional
        Name of a preset (``uncertainty.model.scenario.PRESETS``).

    Returns
    -------
    uncertainty.model.scenario.Scenario

    Raises
    ------
    uncertainty.model.scenario.ScenarioError
        Both given, a missing or unreadable file, or a bad setting.
    """
    if scenario_file and preset_name:
        raise scenario_module.ScenarioError(f"preset: give either a scenario file ({scenario_file}) or "
                                            f"--preset {preset_name}, not both")
    if scenario_file:
        return load_scenario(scenario_file)
    return scenario_module.preset(preset_name or "paper")


def non_negative_int(text):
    """``argparse`` type: an integer >= 0."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {value}")
    return value


def add_run_arguments(parser):
    """The arguments every sub-command that runs a scenario takes: what to run, where to write, how loud."""
    parser.add_argument("scenario", nargs="?", metavar="SCENARIO.toml",
                        help="scenario file: a preset and the settings it changes (see the README); "
                             "without it, --preset (paper by default)")
    parser.add_argument("--preset", choices=scenario_module.PRESETS,
                        help="run a named preset instead of a scenario file (default: paper)")
    parser.add_argument("--out", required=True, metavar="DIR",
                        help="output directory; created, or empty, or (with --overwrite) an earlier result. "
                             "It is written whole or not at all")
    parser.add_argument("--overwrite", action="store_true",
                        help="replace an output directory that holds an earlier result, as a whole")
    parser.add_argument("--quiet", action="store_true",
                        help="print nothing on stdout and no progress (errors still go to stderr)")
