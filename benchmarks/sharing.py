"""Sharing that pays: the paper's and the new ask/give rules, with and without learned trust, against the control.

Two sweeps, each a ``brnes sweep`` spec (resumable, stopped by the first Ctrl-C, runnable on a
Ray cluster with ``--ray``):

1. the ``sharing`` preset (``brnes/experiments/presets/sharing.toml``) into ``--out``: the
   medium scale, 1000 episodes, 5 seeds; rows ``independent`` (no sharing: the control), the
   paper's three frameworks with the paper's rules, and the ``novice`` and ``adhoc`` ask rules
   with and without ``--trust``, without LDP and with each sound mechanism at epsilon 1, 4, 16;
   columns: no attackers, and 40 % attackers of each strategy (``paper``, ``liar``, ``mimic``,
   ``turncoat``: honest for 20 episodes, then a liar);
2. the large scale into ``<out>-large``, no attackers: the control, the paper's frameworks and
   the three best rows of the first table (by their worst reduction across its columns), and
   its best row without LDP and attackers when those three leave it out (the first target's), and
   the rows designed for the large scale (``LARGE_ROWS``) when those leave them out; its spec is
   written beside it as ``<out>-large.toml`` (``brnes sweep <out>-large.toml`` resumes it).

Then ``sharing.md`` and its figures in ``--out`` (``records/sharing.py``; ``brnes report <out>``
rebuilds them from the run folders, the large sweep's included): every cell's honest mean SG
over all episodes with its 95 % interval and its verdict against the control (better / worse /
tie by the intervals), the issue's targets measured, a privacy-utility figure and the best
configuration's learning curve. ``--quick`` (a minute or two) runs ``sharing-quick`` for 30
episodes and 3 seeds, and the large stage for 10 episodes and 2 seeds, into ``runs/sharing-quick``.
``--episodes N`` and ``--seeds N`` set both stages' episodes and seeds (a smoke run: the README test runs
``--quick --episodes 2 --seeds 1``).

    python benchmarks/sharing.py [--workers N] [--ray ADDRESS] [--out runs/sharing] [--quick] [--episodes N] [--seeds N]
"""

from __future__ import annotations

import argparse
import sys
import tomllib
from dataclasses import fields, replace
from pathlib import Path

from brnes.cli.sweep import sweep, write_reports
from brnes.config import RunConfig, SharingConfig
from brnes.errors import BrnesError
from brnes.experiments.spec import spec_from_dict
from brnes.experiments.sweep import manifest_differences
from brnes.runoptions import RunOptions, shown

PAPER_FRAMEWORKS = ("independent", "adhoctd", "darl", "brnes")

# Rows designed for the large scale, measured there whatever their rank in the medium table: asking everyone for
# longer with Da Silva et al.'s rules (docs/sharing.md, "Asking longer, everyone"), with and without trust.
ADHOC_ALL_LABEL = "adhoc0.2-all+adhoc-visit none trust/2.5"
LARGE_ROWS = ("adhoc0.2-all+adhoc-visit none", ADHOC_ALL_LABEL)


def options_of(config: RunConfig) -> dict[str, object]:
    """The run options (beyond scale, attackers, episodes) that set ``config``'s sharing, where not the default."""
    defaults = SharingConfig()
    names = {f.name for f in fields(RunOptions)}
    out: dict[str, object] = {}
    for f in fields(SharingConfig):
        value = getattr(config.sharing, f.name)
        if f.name in names and value != getattr(defaults, f.name):
            out[f.name] = value
    return out


def _toml(value: object) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return f'"{value}"'
    return shown(value)


def large_spec(best: list[RunConfig], seeds: int, episodes: int, name: str) -> str:
    """The large stage's spec: the control and the paper's frameworks, then each of ``best``, without attackers."""
    lines = [
        "# Written by benchmarks/sharing.py from the medium table's best rows: the large scale, no attackers.",
        f'name = "{name}"',
        "description = \"the large scale: the control, the paper's frameworks and the medium table's best rows\"",
        'report = "sharing"',
        f"seeds = {seeds}",
        f"episodes = {episodes}",
        'base = { scale = "large", attackers = 0.0 }',
        "",
        "[[grid]]",
        'label = "paper"',
        "axes = { framework = [" + ", ".join(f'"{f}"' for f in PAPER_FRAMEWORKS) + "] }",
    ]
    for k, config in enumerate(best):
        base = ", ".join(f"{key} = {_toml(v)}" for key, v in options_of(config).items())
        lines += ["", "[[grid]]", f'label = "best-{k + 1}"', f"base = {{ {base} }}"]
    return "\n".join(lines) + "\n"


# The reputation figures of docs/sharing.md (target 2): the configuration asking everyone, with trust, under 40 %
# liars and mimics, and the episodes after which the honest advisees' reputations are read.
REPUTATION_RUN = RunOptions(
    scale="medium",
    framework="brnes",
    ldp="none",
    ask_rule="novice",
    novice_visits=100,
    ask_all=True,
    give_budget=1_000_000,
    trust=True,
    trust_scale=2.5,
    attackers=0.4,
)
# ... and the configuration that met targets 1 and 2: Da Silva et al.'s rules asking longer (v_a = 0.2), unrationed.
ADHOC_ALL_RUN = replace(
    REPUTATION_RUN,
    ask_rule="adhoc",
    ask_param=0.2,
    give_rule="adhoc-visit",
    give_param=0.4,
    ask_budget=10_000_000,
)
REPUTATION_EPISODES = (5, 20, 100, 1000)


def reputations(
    attack: str, seeds: range, episodes: tuple[int, ...] = REPUTATION_EPISODES, run: RunOptions = REPUTATION_RUN
) -> list[str]:
    """Honest advisees' mean reputation of honest and of Byzantine advisors, and the share trusted, after each episode.

    Simulator runs of ``run`` (:data:`REPUTATION_RUN`) under ``attack``, averaged over ``seeds``.
    """
    import numpy as np

    from brnes.simulator import Simulator

    rows: dict[int, list[tuple[float, float, float, float]]] = {e: [] for e in episodes}
    for seed in seeds:
        sim = Simulator(replace(run, attack=attack, seed=seed, episodes=max(episodes)).to_config())
        byzantine = np.asarray(sim.byzantine, dtype=bool)
        honest = ~byzantine
        threshold = sim.config.sharing.trust_threshold
        for episode in range(1, max(episodes) + 1):
            sim.run_episode()
            if episode in rows:
                r = sim.state.trust.reputation
                of_honest = r[np.ix_(honest, honest)][~np.eye(int(honest.sum()), dtype=bool)]
                of_byzantine = r[np.ix_(honest, byzantine)].ravel()
                rows[episode].append(
                    (
                        float(of_honest.mean()),
                        float((of_honest >= threshold).mean()),
                        float(of_byzantine.mean()),
                        float((of_byzantine >= threshold).mean()),
                    )
                )
    lines = [f"40 % {attack}: honest advisees' reputation of honest | {attack} advisors (mean, share trusted)"]
    for episode, values in rows.items():
        h, ht, b, bt = np.mean(np.array(values), axis=0)
        lines.append(f"  after episode {episode:4d}: {h:.2f} ({ht:.0%} trusted) | {b:.2f} ({bt:.0%} trusted)")
    return lines


def large_stage_mismatch(large: Path, text: str) -> str | None:
    """Why ``large`` cannot take the large stage ``text`` describes, or None.

    Its rows come from the medium table, so a medium sweep whose best rows changed (new rows, more
    seeds) asks for another large sweep than the one in ``large``. ``brnes sweep`` would refuse it
    too, but naming ``--out``, which the user of this script never gave for the large stage.
    """
    asked = spec_from_dict(tomllib.loads(text), large.name)
    differences = manifest_differences(large, asked)
    if not differences:
        return None
    said = ", ".join(f"{k} {old} (now {new})" for k, (old, new) in differences.items() if k != "axis_order")
    return (
        f"{large} holds the large stage of another medium table ({said or 'other rows'}): "
        f"move it away (or delete it) to run the large stage of the table in {large.parent}"
    )


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--workers", type=int, default=None, help="worker processes (every core)")
    ap.add_argument("--ray", default=None, help="run on the Ray cluster at this address (as brnes sweep --ray)")
    ap.add_argument("--out", type=Path, default=None, help="sweep folder (runs/sharing; runs/sharing-quick)")
    ap.add_argument("--quick", action="store_true", help="a minute or two: the quick grid, 30 episodes, 3 seeds")
    ap.add_argument(
        "--episodes", type=int, default=None, help="episodes per run of both stages (1000 and 1000; 30 and 10 quick)"
    )
    ap.add_argument("--seeds", type=int, default=None, help="seeds per cell of both stages (5 and 5; 3 and 2 quick)")
    ap.add_argument(
        "--reputations",
        action="store_true",
        help="only the reputation figures (docs/sharing.md, target 2): simulator runs, about a minute; "
        "with --quick 30 episodes, 1 seed",
    )
    args = ap.parse_args()
    if args.reputations:
        for name, run in (("novice100-all none trust/2.5", REPUTATION_RUN), (ADHOC_ALL_LABEL, ADHOC_ALL_RUN)):
            print(name)
            for attack in ("liar", "mimic"):
                if args.quick:
                    print("\n".join(reputations(attack, range(1, 2), (5, 30), run)))
                else:
                    print("\n".join(reputations(attack, range(1, 6), run=run)))
        return 0
    preset = "sharing-quick" if args.quick else "sharing"
    out: Path = args.out or Path("runs") / preset
    seeds, episodes = (2, 10) if args.quick else (5, 1000)
    typed = {} if args.episodes is None else {"episodes": args.episodes}
    episodes, seeds = args.episodes or episodes, args.seeds or seeds
    try:
        code = sweep(None, preset, [], args.seeds, typed, out, args.workers, args.ray, 0)
        if code != 0:
            return code
        from brnes.records.sharing import best_configurations

        best = best_configurations(out, also=LARGE_ROWS)
        large = out.parent / f"{out.name}-large"
        text = large_spec(best, seeds, episodes, large.name)
        stale = large_stage_mismatch(large, text)
        if stale:
            print(f"error: {stale}", file=sys.stderr)
            return 1
        spec = out.parent / f"{out.name}-large.toml"
        spec.write_text(text)
        code = sweep(spec, None, [], None, {}, large, args.workers, args.ray, 0)
        if code != 0:
            return code
        write_reports(out, out, "sharing")  # now with the large sweep beside it
    except BrnesError as e:  # a user's mistake (a folder of another sweep, a bad count): one line, as brnes says it
        print(f"error: {e.message}", file=sys.stderr)
        return 1
    print((out / "sharing.md").read_text())
    return 0


if __name__ == "__main__":
    sys.exit(main())
