"""Ship the policies of canonical runs: aec_events/pretrained/, docs/ pictures, results.json.

    python scripts/ship_results.py RUN_DIR [RUN_DIR ...] [--commit SHA]

Each RUN_DIR is an `aec-events train --out` folder. Its policy is named by what it is,
``{kind}-o{offset:+g}-seed{seed}`` (events-o+15-seed0, frames-o-15-seed0, event-encoder-o+15-seed0,
recorded-o+10-seed0),
and shipped only if its configuration is at the defaults of its kind in every field that
changes what it learns (aec_events.pretrained.departures_from_defaults); a run that is not is
refused and nothing is written. A run at the defaults ships whether or not it meets the bars
of its kind (every seed of a setting, not the best one): results.json records which
(``bars_met``). For each run: policy.pt is copied to
aec_events/pretrained/NAME.pt, its picture drawn to docs/NAME.png (and a recorded run's
anaglyphs copied to docs/NAME-anaglyphs.png), and results.json gets its evaluation on the
paper's grid (no figure is typed by hand) with the full configuration, the command that trains
it again and the commit of the code that trained it (--commit; default: this checkout's HEAD).
Prints the tables of all shipped policies, one by one and over seeds (``--table``: only
those), and writes them in place of the tables there into docs/results.md and README.md
(``--readme`` alone: only that).
"""
import argparse
import json
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

from aec_events import evaluate, load_policy
from aec_events.metrics import over_seeds
from aec_events.sweep import markdown_table
from aec_events.plots import plot_policies
from aec_events.config import TrainConfig
from aec_events.pretrained import (EXECUTION_FIELDS, PRETRAINED_DIR, RESULTS_FILE, bars_met,
                                   departures_from_defaults, kind_of, name_for,
                                   resolved_config)

ROOT = Path(__file__).resolve().parents[1]
ALWAYS = ("input", "iterations", "offset_deg", "seed")


def train_options() -> dict[str, str]:
    """The options of `aec-events train`, by destination."""
    from aec_events.cli import build_parser
    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    return {a.dest: a.option_strings[0] for a in sub.choices["train"]._actions if a.option_strings}


def train_command(config: dict, out: str) -> str:
    """The `aec-events train` command of a configuration: its setting, and every other field
    that differs from the command's own defaults (execution-only fields left out): for a kind
    of an event-driven encoder its ``--encoder`` too."""
    defaults = TrainConfig().to_dict()
    options = train_options()
    args = ["aec-events", "train"]
    for key, value in config.items():
        if key in EXECUTION_FIELDS or (key not in ALWAYS and value == defaults.get(key)):
            continue
        option = options.get(key)  # the options are named by their config field
        if option is None or isinstance(value, (dict, list)):
            raise ValueError(f"{key} = {value!r} has no `aec-events train` option")
        args += [option, f"{value:g}" if isinstance(value, float) else str(value)]
    return shlex.join(args + ["--out", out])


def results_table(results: dict) -> str:
    """The table of the shipped policies, one by one (docs/results.md)."""
    rows = ["| policy | input | scenes | offset | Cs RMSE (zero torsion) | Cs f | Cg RMSE (zero torsion) | Cg f "
            "| iterations | to 0.5 deg | bars |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    for name, r in sorted(results.items(), key=lambda item: (item[0].rsplit("-o", 1)[0], item[1]["offset_deg"])):
        cs, cg, config = r["cycloversion"], r["cyclovergence"], r["config"]
        held = config.get("learn", "both") == "cyclovergence"
        encoder = config.get("encoder", "dense")
        kind = ("recorded events, Cg learned alone" if config.get("recording") else
                f"events, {encoder} encoder" if encoder != "dense" else config["input"])
        scenes = Path(config["textures"]).name if config.get("textures") else "default"
        rows.append(f"| `{name}` | {kind} | {scenes} | {r['offset_deg']:+g} "
                    + (f"| held at 0 ({cs['zero_torsion_rmse_deg']:.2f}) | - " if held else
                       f"| {cs['rmse_deg']:.2f} ({cs['zero_torsion_rmse_deg']:.2f}) | {cs['fit']['f']:+.2f} ")
                    + f"| {cg['rmse_deg']:.2f} ({cg['zero_torsion_rmse_deg']:.2f}) | {cg['fit']['f']:+.2f} "
                    f"| {config['iterations']} | {r.get('iterations_to_rmse_0.5') or '-'} "
                    f"| {'met' if r['bars_met'] else 'missed'} |")
    return "\n".join(rows)


def seeds_table(results: dict) -> str:
    """The README's table of each setting (kind and offset) over its shipped seeds: mean +- sd
    of each policy's RMSE and f, the worst seed of each, how many seeds meet the bars."""
    rows = [{"setting": name.rsplit("-seed", 1)[0], "seed": r["config"]["seed"], "status": "done",
             "cs_rmse_deg": r["cycloversion"]["rmse_deg"], "cs_f": r["cycloversion"]["fit"]["f"],
             "cg_rmse_deg": r["cyclovergence"]["rmse_deg"], "cg_f": r["cyclovergence"]["fit"]["f"],
             "bars": "yes" if r["bars_met"] else "no"}
            for name, r in sorted(results.items(), key=lambda item: item[0])
            if r["config"].get("learn", "both") == "both"]
    cells = over_seeds(rows, ["setting"])
    return "\n".join(markdown_table(cells)) if cells else ""


def with_table(text: str, header: str, table: str) -> str:
    """Markdown text with the table starting ``header`` replaced by ``table``: its rows up to a
    paper's row (which stays) or the next blank line."""
    lines = text.split("\n")
    start = next((i for i, line in enumerate(lines) if line.startswith(header)), None)
    if start is None:
        raise ValueError(f"no table starting {header!r}")
    stop = next(i for i in range(start, len(lines) + 1)
                if i == len(lines) or lines[i].startswith("| paper") or not lines[i].strip())
    return "\n".join(lines[:start] + table.split("\n") + lines[stop:])


# where the tables are: the policies' in docs/results.md, the seeds' in the README
POLICY_TABLE = ("docs/results.md", "| policy | input | scenes |")
SEEDS_TABLE = ("README.md", "| setting | seeds done |")


def write_tables(results: dict) -> None:
    for (file, header), table in ((POLICY_TABLE, results_table(results)), (SEEDS_TABLE, seeds_table(results))):
        if table:
            path = ROOT / file
            path.write_text(with_table(path.read_text(), header, table))


def shipped_results() -> dict:
    """results.json of what is shipped (empty before the first policy ships)."""
    path = PRETRAINED_DIR / RESULTS_FILE
    return json.loads(path.read_text()) if path.is_file() else {}


def head_commit() -> str:
    return subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True, text=True,
                          check=True).stdout.strip()


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="*", type=Path, metavar="RUN_DIR")
    parser.add_argument("--table", action="store_true", help="print the table of what is shipped, ship nothing")
    parser.add_argument("--readme", action="store_true", help="write the tables of what is shipped into docs/results.md and README.md")
    parser.add_argument("--commit", help="commit of the code that trained the runs (default: HEAD)")
    args = parser.parse_args(argv)
    if args.table or args.readme or not args.runs:
        results = shipped_results()
        if args.readme:
            write_tables(results)
        else:
            print(results_table(results) + "\n\n" + seeds_table(results))
        return 0

    runs, refused = {}, []
    for run in args.runs:
        policy = load_policy(run / "policy.pt")
        name = name_for(policy.config)
        departures = departures_from_defaults(policy.config)
        if departures:
            refused.append(f"{run}: not at the defaults of {kind_of(policy.config)}:\n  "
                           + "\n  ".join(departures))
        elif name in runs:
            refused.append(f"{run}: the same setting as {runs[name][0]} ({name})")
        else:
            try:
                runs[name] = (run, policy, train_command(policy.config, f"runs/{name}"))
            except ValueError as exc:
                refused.append(f"{run}: {exc}")
    if refused:
        print("ship_results: nothing shipped\n" + "\n".join(refused), file=sys.stderr)
        return 2

    commit = args.commit or head_commit()
    results = shipped_results()
    (ROOT / "docs").mkdir(exist_ok=True)
    for name, (run, policy, command) in runs.items():
        shutil.copyfile(run / "policy.pt", PRETRAINED_DIR / f"{name}.pt")
        shipped = load_policy(PRETRAINED_DIR / f"{name}.pt")
        plot_policies(shipped, ROOT / "docs" / f"{name}.png", title=name)
        entry = evaluate(shipped)
        entry["config"] = resolved_config(shipped.config)  # every field, as the run ran it
        entry["command"] = command
        entry["commit"] = commit
        if (run / "alignment.json").is_file():   # a recorded run: the eyes' residual offset
            entry["alignment"] = json.loads((run / "alignment.json").read_text())
        if (run / "anaglyphs.png").is_file():
            shutil.copyfile(run / "anaglyphs.png", ROOT / "docs" / f"{name}-anaglyphs.png")
        entry["bars_met"] = bars_met(name, entry)
        results[name] = entry
        print(f"{run} -> {name}" + ("" if entry["bars_met"] else " (its bars are not met)"), file=sys.stderr)
    (PRETRAINED_DIR / RESULTS_FILE).write_text(json.dumps(dict(sorted(results.items())), indent=2) + "\n")
    write_tables(results)
    print(results_table(results) + "\n\n" + seeds_table(results))
    return 0


if __name__ == "__main__":
    sys.exit(main())
