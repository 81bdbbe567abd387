"""Options shared by every command that starts a run (``sim``, ``env``, ``swarm up``), and the field -> flag map.

Values are checked by the library's config classes, whose errors name a config or settings
field; :func:`user_message` reports them under the flag a user typed (:data:`FLAG_OF_FIELD`),
so every command speaks of ``--attackers``, not of ``attack.fraction``.
"""

from __future__ import annotations

import copy
import functools
import inspect
from collections.abc import Callable
from dataclasses import fields
from pathlib import Path
from typing import Annotated, Any, get_args

import typer

from brnes.cli import display
from brnes.config import (
    AGGREGATORS,
    ASK_RULES,
    ATTACK_STRATEGIES,
    FRAMEWORKS,
    GIVE_RULES,
    LDP_MECHANISMS,
    SCALES,
    TRUST_BY,
    RunConfig,
    SharingConfig,
)
from brnes.errors import BrnesError
from brnes.runoptions import RunOptions as RunOptions  # the run options live in the core; re-exported here
from brnes.runoptions import shown

RUN = "Run options"
PRESET = "from --scale"
"""What ``--help`` shows as the default of a grid option the scale preset sets."""
OFF = "off"
"""What ``--help`` shows as the default of a flag that is off unless given (Typer shows nothing for those)."""

Scale = Annotated[str, typer.Option("--scale", help=f"Paper scale preset: {', '.join(SCALES)}.", rich_help_panel=RUN)]
Height = Annotated[int | None, typer.Option("--height", help="Grid rows.", show_default=PRESET, rich_help_panel=RUN)]
Width = Annotated[int | None, typer.Option("--width", help="Grid columns.", show_default=PRESET, rich_help_panel=RUN)]
Agents = Annotated[
    int | None, typer.Option("--agents", help="Number of agents.", show_default=PRESET, rich_help_panel=RUN)
]
Obstacles = Annotated[
    int | None, typer.Option("--obstacles", help="Number of obstacles.", show_default=PRESET, rich_help_panel=RUN)
]
FrameworkOpt = Annotated[
    str, typer.Option("--framework", help=f"Sharing framework: {', '.join(FRAMEWORKS)}.", rich_help_panel=RUN)
]
Attackers = Annotated[
    float, typer.Option("--attackers", help="Fraction of Byzantine agents, in [0, 1].", rich_help_panel=RUN)
]
Attack = Annotated[
    str, typer.Option("--attack", help=f"Byzantine strategy: {', '.join(ATTACK_STRATEGIES)}.", rich_help_panel=RUN)
]
Epsilon = Annotated[float, typer.Option("--epsilon", help="LDP privacy budget per answer (> 0).", rich_help_panel=RUN)]
Ldp = Annotated[
    str, typer.Option("--ldp", help=f"LDP of brnes and darl answers: {', '.join(LDP_MECHANISMS)}.", rich_help_panel=RUN)
]
Aggregate = Annotated[
    str,
    typer.Option(
        "--aggregate",
        help=f"How an advisee combines answers, per action: {', '.join(AGGREGATORS)}.",
        rich_help_panel=RUN,
    ),
]
Trim = Annotated[
    float, typer.Option("--trim", help="trimmed-mean: fraction dropped at each end, in [0, 0.5].", rich_help_panel=RUN)
]
ClipRadius = Annotated[
    float,
    typer.Option(
        "--clip-radius",
        help="clipped-mean: how far an answer may pull from the own value (Q units).",
        rich_help_panel=RUN,
    ),
]
Ledger = Annotated[
    bool,
    typer.Option(
        "--ledger/--no-ledger",
        help="Privacy ledger: epsilon per requester; repeated requests get the same answer.",
        rich_help_panel=RUN,
    ),
]
PrivacyCap = Annotated[
    float | None,
    typer.Option(
        "--privacy-cap",
        help="Epsilon an advisor spends on one requester before refusing (implies --ledger).",
        show_default="no cap",
        rich_help_panel=RUN,
    ),
]
TrustPositions = Annotated[
    bool,
    typer.Option(
        "--trust-positions/--check-positions",
        help="Draw neighbour zones from the positions peers claim (the paper's rule; spoofable), "
        "or check claims against the environment's.",
        rich_help_panel=RUN,
    ),
]
AskAll = Annotated[
    bool,
    typer.Option(
        "--ask-all/--ask-zone",
        help="Ask every other agent, or only those in BRNES's neighbour zone (AdhocTD and DA-RL ask everyone).",
        rich_help_panel=RUN,
    ),
]
AskBudget = Annotated[
    int,
    typer.Option(
        "--ask-budget", help="Asking steps of an advisee over the run (B_tot of the EHC).", rich_help_panel=RUN
    ),
]
GiveBudget = Annotated[
    int, typer.Option("--give-budget", help="Answers of an advisor over the run.", rich_help_panel=RUN)
]
Weight = Annotated[float, typer.Option("--weight", help="BRNES aggregation weight w, in [0, 1].", rich_help_panel=RUN)]
AskRuleOpt = Annotated[
    str,
    typer.Option(
        "--ask-rule",
        help=f"When an advisee asks: {', '.join(ASK_RULES)} (paper: the EHC; adhoc: Da Silva et al.'s "
        "(1 + v_a)^-sqrt(visits); novice: every visit while visits <= --novice-visits).",
        rich_help_panel=RUN,
    ),
]
GiveRuleOpt = Annotated[
    str,
    typer.Option(
        "--give-rule",
        help=f"When an advisor answers: {', '.join(GIVE_RULES)} (paper: the EGC; adhoc-*: Da Silva et al.'s "
        "probabilities).",
        rich_help_panel=RUN,
    ),
]
AskParam = Annotated[float, typer.Option("--ask-param", help="v_a of --ask-rule adhoc (> 0).", rich_help_panel=RUN)]
GiveParam = Annotated[
    float, typer.Option("--give-param", help="v_b of --give-rule adhoc-visit / adhoc-td (> 0).", rich_help_panel=RUN)
]
NoviceVisits = Annotated[
    int,
    typer.Option(
        "--novice-visits", help="--ask-rule novice asks while its visits are at most this.", rich_help_panel=RUN
    ),
]
RampVisits = Annotated[
    int,
    typer.Option(
        "--ramp-visits",
        help="BRNES's w grows from 0 to --weight over an advisee's first this many visits to a state (0: fixed w).",
        rich_help_panel=RUN,
    ),
]
Trust = Annotated[
    bool,
    typer.Option(
        "--trust/--no-trust",
        help="Learned reputation of every advisor: answers of advisors below --trust-threshold are not merged.",
        rich_help_panel=RUN,
    ),
]
TrustVisits = Annotated[
    int,
    typer.Option(
        "--trust-visits", help="An answer is judged once the advisee's own visits reach this.", rich_help_panel=RUN
    ),
]
TrustRate = Annotated[
    float,
    typer.Option("--trust-rate", help="Step of the reputation toward each score, in (0, 1].", rich_help_panel=RUN),
]
TrustPrior = Annotated[
    float, typer.Option("--trust-prior", help="Reputation before any judgement, in [0, 1].", rich_help_panel=RUN)
]
TrustThreshold = Annotated[
    float,
    typer.Option(
        "--trust-threshold", help="Least reputation whose answers are merged, in [0, 1].", rich_help_panel=RUN
    ),
]
TrustScale = Annotated[
    float,
    typer.Option(
        "--trust-scale",
        help="Mean distance (Q units) from the advisee's own values at which an answer scores 0 (> 0).",
        rich_help_panel=RUN,
    ),
]
TrustBy = Annotated[
    str,
    typer.Option(
        "--trust-by",
        help=f"What reputations learn from: {', '.join(TRUST_BY)} (own: answers against the advisee's own later "
        "values; td: consecutive answers against the step taken, their TD error).",
        rich_help_panel=RUN,
    ),
]
TurnEpisode = Annotated[
    int,
    typer.Option(
        "--turn-episode", help="--attack turncoat: the first episode (0-based) it lies in.", rich_help_panel=RUN
    ),
]
Episodes = Annotated[int, typer.Option("--episodes", help="Episodes to learn for (>= 0).", rich_help_panel=RUN)]
Seed = Annotated[
    int | None,
    typer.Option("--seed", help="Root seed; drawn and printed when absent.", show_default="drawn", rich_help_panel=RUN),
]
Out = Annotated[
    Path | None,
    typer.Option("--out", help="Run folder.", show_default="runs/<command>-<UTC time>-s<seed>", rich_help_panel=RUN),
]

# The field an error names -> the flag a user types (the library names fields, only the CLI names flags).
FLAG_OF_FIELD: dict[str, str] = {
    # RunConfig fields, through RunOptions (``sim``, ``env``, ``swarm up``)
    "scale": "--scale",
    "height": "--height",
    "width": "--width",
    "agents": "--agents",
    "obstacles": "--obstacles",
    "framework": "--framework",
    "fraction": "--attackers",
    "strategy": "--attack",
    "epsilon": "--epsilon",
    "ldp": "--ldp",
    "aggregate": "--aggregate",
    "trim": "--trim",
    "clip_radius": "--clip-radius",
    "ledger": "--ledger",
    "privacy_cap": "--privacy-cap",
    "trust_positions": "--trust-positions",
    "ask_all": "--ask-all",
    "ask_budget": "--ask-budget",
    "give_budget": "--give-budget",
    "weight": "--weight",
    "ask_rule": "--ask-rule",
    "give_rule": "--give-rule",
    "ask_param": "--ask-param",
    "give_param": "--give-param",
    "novice_visits": "--novice-visits",
    "ramp_visits": "--ramp-visits",
    "trust": "--trust",
    "trust_visits": "--trust-visits",
    "trust_rate": "--trust-rate",
    "trust_prior": "--trust-prior",
    "trust_threshold": "--trust-threshold",
    "trust_scale": "--trust-scale",
    "trust_by": "--trust-by",
    "turn_episode": "--turn-episode",
    "episodes": "--episodes",
    "seed": "--seed",
    # settings of the daemons (EnvSettings, AgentSettings, RogueSettings, SpySettings)
    "out": "--out",
    "resume": "--resume",
    "guests": "--guests",
    "min_agents": "--min-agents",
    "step_timeout": "--step-timeout",
    "join_timeout": "--join-timeout",
    "agent": "--id",
    "checkpoint_dir": "--checkpoint-dir",
    "target": "--target",
    "queries_per_step": "--queries-per-step",
    # NetOptions
    "swarm": "--swarm",
    "connect": "--connect",
    "listen": "--listen",
    "config_file": "--config",
    "multicast": "--multicast",
    "creds": "--creds",
    # other commands' settings (``bench paper``, ``sweep``, ``creds``)
    "seeds": "--seeds",
    "workers": "--workers",
    "ray": "--ray",
    "retries": "--retries",
    "name": "--name",
}

# Where one field name means another flag in one command ("" for none): the rogue's ``strategy``
# setting is its ``--strategy``, not the run config's ``--attack``; the run folders of a sweep are
# chosen by the sweep, not by ``--out`` (their errors name the folder).
FLAG_OVERRIDES: dict[str, dict[str, str]] = {
    "rogue": {"strategy": "--strategy"},
    "bench paper": {"out": ""},
    "sweep": {"out": ""},
}


def flag_of(field: str, command: str = "") -> str | None:
    """The flag that sets ``field`` in ``command`` (e.g. ``"swarm up"``): ``""`` when none does, ``None`` if unknown."""
    return FLAG_OVERRIDES.get(command, {}).get(field, FLAG_OF_FIELD.get(field))


def user_message(error: BrnesError, command: str = "") -> str:
    """``"<flag>: <message>"`` for a library error naming a field (the field itself when no flag is known for it)."""
    if error.field is None:
        return error.message
    flag = flag_of(error.field, command)
    if flag == "":
        return error.message
    return f"{flag or error.field}: {error.message}"


def useless_options(config: RunConfig) -> list[str]:
    """Options a user gave that change nothing in this run, each said as a warning (the run goes on).

    ``--attackers`` under ``independent``: its agents never ask or answer, so a Byzantine agent
    has nobody to lie to; a user comparing frameworks at one attacker fraction may mean it, so
    it is not an error. Likewise every sharing option (``--trust``, ``--ask-rule``, ``--ldp``, ...)
    set away from its default under ``independent``.
    """
    notes: list[str] = []
    n, attack = config.grid.agents, config.attack
    if config.sharing.framework == "independent" and attack.fraction > 0:
        count = attack.count(n)
        notes.append(
            f"--attackers {attack.fraction:g} with --framework independent: independent agents share no advice, "
            f"so the {count} Byzantine agent{'s' if count != 1 else ''} of {n} give no false advice; "
            "they only learn alone and are left out of the honest figures"
        )
    if config.sharing.framework == "independent":
        defaults = SharingConfig()
        given = [
            _said(f.name, getattr(config.sharing, f.name))
            for f in fields(SharingConfig)
            if f.name != "framework" and f.name in FLAG_OF_FIELD
            if getattr(config.sharing, f.name) != getattr(defaults, f.name)
        ]
        if given:
            notes.append(
                f"{', '.join(given)} with --framework independent: independent agents neither ask nor answer, "
                f"so {'this option changes' if len(given) == 1 else 'these options change'} nothing"
            )
    return notes


def _said(field: str, value: object) -> str:
    """``--trust`` or ``--ask-rule adhoc``: an option as a user typed it."""
    flag = FLAG_OF_FIELD[field]
    return flag if value is True else f"{flag} {value if isinstance(value, str) else shown(value)}"


# The run options every run-starting command takes, in --help order: (name, annotation).
_RUN_PARAMETERS: list[tuple[str, Any]] = [
    ("scale", Scale),
    ("height", Height),
    ("width", Width),
    ("agents", Agents),
    ("obstacles", Obstacles),
    ("framework", FrameworkOpt),
    ("attackers", Attackers),
    ("attack", Attack),
    ("epsilon", Epsilon),
    ("ldp", Ldp),
    ("aggregate", Aggregate),
    ("trim", Trim),
    ("clip_radius", ClipRadius),
    ("ledger", Ledger),
    ("privacy_cap", PrivacyCap),
    ("trust_positions", TrustPositions),
    ("ask_all", AskAll),
    ("ask_budget", AskBudget),
    ("give_budget", GiveBudget),
    ("weight", Weight),
    ("ask_rule", AskRuleOpt),
    ("give_rule", GiveRuleOpt),
    ("ask_param", AskParam),
    ("give_param", GiveParam),
    ("novice_visits", NoviceVisits),
    ("ramp_visits", RampVisits),
    ("trust", Trust),
    ("trust_visits", TrustVisits),
    ("trust_rate", TrustRate),
    ("trust_prior", TrustPrior),
    ("trust_threshold", TrustThreshold),
    ("trust_scale", TrustScale),
    ("trust_by", TrustBy),
    ("turn_episode", TurnEpisode),
    ("episodes", Episodes),
]

Command = Callable[..., Any]


def add_options(
    receives: str, options: list[inspect.Parameter], build: Callable[[dict[str, Any]], object]
) -> Callable[[Command], Command]:
    """Give a Typer command the ``options`` and hand it ``build(their values)`` as its parameter ``receives``.

    Typer reads a command's options from its signature, so this writes them into the
    wrapper's signature once instead of repeating them in every command that takes them.
    The command's own parameters keep their ``Annotated`` metadata (help, envvar, panel):
    its string annotations (``from __future__ import annotations``) are evaluated here.
    """
    names = [p.name for p in options]

    def wrap(command: Command) -> Command:
        parameters = inspect.signature(command).parameters.values()
        own = [
            p.replace(kind=inspect.Parameter.KEYWORD_ONLY, annotation=_evaluated(p.annotation, command))
            for p in parameters
            if p.name != receives
        ]

        @functools.wraps(command)
        def run(**kwargs: Any) -> Any:
            value = build({name: kwargs.pop(name) for name in names})
            return command(**{receives: value}, **kwargs)

        signature = inspect.Signature([*options, *own])
        setattr(run, "__signature__", signature)  # what inspect.signature, and so Typer, reads  # noqa: B010
        run.__annotations__ = {p.name: p.annotation for p in signature.parameters.values()}
        return run

    return wrap


def _evaluated(annotation: Any, command: Command) -> Any:
    """An annotation as an object: a string (``from __future__ import annotations``) is evaluated in its module.

    As ``inspect.signature(eval_str=True)`` does, but for the parameters Typer reads only (the
    received one may be typed with a name the module does not hold).
    """
    if not isinstance(annotation, str):
        return annotation
    return eval(annotation, vars(inspect.getmodule(inspect.unwrap(command))))


def with_run_options(*, episodes: int = 1000) -> Callable[[Command], Command]:
    """Give a Typer command every run option; it receives them checked, as ``options: RunOptions``."""
    defaults = {f.name: f.default for f in fields(RunOptions)} | {"episodes": episodes}
    params = [
        inspect.Parameter(name, inspect.Parameter.KEYWORD_ONLY, default=defaults[name], annotation=ann)
        for name, ann in _RUN_PARAMETERS
    ]

    def build(values: dict[str, Any]) -> RunOptions:
        options = RunOptions(**values)
        config = options.to_config()  # reject bad options before a seed is drawn, a folder made or a process spawned
        for note in useless_options(config):
            display.warning(note)
        return options

    return add_options("options", params, build)


def with_base_options() -> Callable[[Command], Command]:
    """Give a Typer command every run option, unset unless typed; it receives those typed as ``base: dict``.

    ``brnes sweep``: an option typed there is the sweep's base value (over the spec's own base),
    so an option not typed must stay apart from one typed with its default value.
    """
    params = []
    for name, ann in _RUN_PARAMETERS:
        base_type, info = get_args(ann)
        info = copy.copy(info)
        default = getattr(RunOptions(), name)
        info.show_default = f"the spec's, else {display_default(name, default)}"
        params.append(
            inspect.Parameter(
                name, inspect.Parameter.KEYWORD_ONLY, default=None, annotation=Annotated[base_type | None, info]
            )
        )

    def build(values: dict[str, Any]) -> dict[str, Any]:
        return {name: value for name, value in values.items() if value is not None}

    return add_options("base", params, build)


def display_default(name: str, default: object) -> str:
    """A run option's own default as ``--help`` shows it: ``small``, ``1.0``, ``from --scale``, ``off``, ``no cap``."""
    if default is None:
        return "no cap" if name == "privacy_cap" else PRESET
    if isinstance(default, bool):
        return "on" if default else OFF
    return str(default)
