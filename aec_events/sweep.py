"""Sweeps: a grid of training runs, each ``aec-events train`` itself, run in parallel on Ray.

A spec fixes some TrainConfig fields for every run (``base``) and lists values of others
(``grid``); every combination is one run, named by its grid values in the grid's order (as
events-o+15-seed1-noise0.5) and written to SWEEP_DIR/<name> as ``train --out`` writes a run
dir. Ray runs them, on a local instance or on a cluster; each task calls the command line's
``main(["train", ...])`` in a worker process of its own, its output in the run's ``train.log``.
Before anything runs every run dir is checked against the spec: a finished run is skipped, a
run with a checkpoint resumes from it (``train --resume``), and a run dir whose config differs
from the spec is an error. A run that fails leaves ``error.txt`` and does not stop the others.
At the end the runs' ``eval.json`` (the evaluation ``train`` ran) are gathered into
``results.csv`` and ``results.md`` (docs/sweeps.md).
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import importlib.util
import itertools
import json
import math
import os
import re
import shlex
import socket
import sys
import time
import tomllib
import traceback
from pathlib import Path

from .checkpoint import CheckpointError, read_checkpoint
from .config import ConfigError, TrainConfig
from .metrics import OVER_SEEDS, over_seeds
from .pretrained import bars_met

SPEC_FILE = "sweep.json"
SPEC_FORMAT = "aec-events-sweep/1"
LOG_FILE, ERROR_FILE = "train.log", "error.txt"
FINAL_FILES = ("config.json", "checkpoint.pt", "policy.pt", "eval.json")  # train's, in writing order
# a sweep's runs share the cores: one torch thread each unless the spec says otherwise
SWEEP_DEFAULTS = {"threads": 1}
# the packages a Ray worker imports, shipped from the driver's tree (the same code everywhere)
PACKAGES = ("aec_events", "emulator", "firmware_model")
OBJECT_STORE_BYTES = 100 * 2 ** 20   # a local instance passes only small results
ERROR_LINES = 20
INTERRUPTED = 130   # cli.main's exit status on Ctrl-C
# how a grid value shows in a run's name: a short label before the number, or the bare word
LABELS = {"offset_deg": "o", "seed": "seed", "motor_noise_deg": "noise", "n_subspaces": "n",
          "iterations": "it"}
BARE = ("input", "encoder")
PATH_FIELDS = ("textures", "gassom_from", "recording")
METRICS = ("cs_rmse_deg", "cg_rmse_deg", "cs_zero_torsion_rmse_deg", "cg_zero_torsion_rmse_deg",
           "cs_f", "cg_f")


class SweepError(ValueError):
    pass


# --- the spec ---------------------------------------------------------------------------------
def option_fields() -> dict:
    """The TrainConfig fields a sweep may set: train's options, by field name."""
    from .cli import run_options
    return {f.name: f for f in run_options()}


def field_name(key: str) -> str:
    """A spec key as a TrainConfig field: its name or its flag (``offset``, ``motor-noise``)."""
    options = option_fields()
    for name, f in options.items():
        if key in (name, (f.metadata["flag"] or "--" + name.replace("_", "-"))[2:]):
            return name
    if key in TrainConfig.__dataclass_fields__:
        raise ConfigError(f"sweep: {key} is not an option of aec-events train (a sweep's runs are "
                          f"train runs)")
    raise ConfigError(f"sweep: unknown key {key!r}; keys are train's options: {', '.join(options)}")


def parse_value(text: str):
    """A command-line value: JSON (a number, true, a list), or else the word itself."""
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def parse_grid(items: list[str] | None) -> dict:
    """``KEY=V1,V2`` items as grid entries (each value read as JSON, or kept as a word)."""
    grid = {}
    for item in items or []:
        key, sep, values = item.partition("=")
        if not sep or not values:
            raise ConfigError(f"--grid expects KEY=V1,V2,..., got {item!r}")
        grid[key] = [parse_value(v) for v in values.split(",")]
    return grid


@dataclasses.dataclass
class Spec:
    """``base``: fields every run shares; ``grid``: field -> values, one run per combination,
    the runs named by these values in this order. Keys are TrainConfig field names."""
    base: dict = dataclasses.field(default_factory=dict)
    grid: dict = dataclasses.field(default_factory=dict)

    def __post_init__(self):
        self.base = {field_name(k): v for k, v in self.base.items()}
        self.grid = {field_name(k): v for k, v in self.grid.items()}
        for key, values in self.grid.items():
            if not isinstance(values, list) or not values:
                raise ConfigError(f"sweep grid {key}: a non-empty list of values, got {values!r}")
        both = sorted(set(self.base) & set(self.grid))
        if both:
            raise ConfigError(f"sweep: {', '.join(both)} both fixed and in the grid")

    @classmethod
    def read(cls, path: Path) -> "Spec":
        """A spec file: TOML (``[base]`` and ``[grid]`` tables) or JSON (the same, or a
        SWEEP_DIR's sweep.json)."""
        path = Path(path)
        try:
            data = (tomllib.loads if path.suffix == ".toml" else json.loads)(path.read_text())
        except (tomllib.TOMLDecodeError, json.JSONDecodeError) as exc:
            raise ConfigError(f"{path}: not a valid spec: {exc}") from None
        data = {k: v for k, v in data.items() if k not in ("format", "runs")}
        unknown = set(data) - {"base", "grid"}
        if unknown:
            raise ConfigError(f"{path}: unknown table(s) {', '.join(sorted(unknown))}; a spec has "
                              f"[base] (fixed for every run) and [grid] (KEY = [values])")
        return cls(dict(data.get("base", {})), dict(data.get("grid", {})))

    def merged(self, fixed: dict, grid: dict) -> "Spec":
        """This spec with ``fixed`` fields over its base and ``grid`` entries over its grid."""
        grid = {field_name(k): v for k, v in grid.items()}
        base = {k: v for k, v in self.base.items() if k not in grid}
        return Spec({**base, **fixed}, {**self.grid, **grid})

    def to_dict(self) -> dict:
        return {"format": SPEC_FORMAT, "base": self.base, "grid": self.grid}

    def runs(self, out: Path) -> list["Run"]:
        """Every combination of the grid, its config checked (the error names the run)."""
        if not self.grid:
            raise ConfigError("sweep: no grid: give [grid] KEY = [V1, V2] in the spec or --grid KEY=V1,V2")
        runs, names = [], {}
        for combination in itertools.product(*self.grid.values()):
            values = dict(zip(self.grid, combination))
            name = run_name(values)
            try:
                config = TrainConfig(**{**SWEEP_DEFAULTS, **self.base, **values})
            except ConfigError as exc:
                raise ConfigError(f"sweep run {name}: {exc}") from None
            if name in names:
                raise ConfigError(f"sweep: two runs named {name} ({names[name]} and {values})")
            names[name] = values
            runs.append(Run(name, values, config, Path(out) / name))
        return runs


def name_part(key: str, value) -> str:
    """One grid value as it shows in a run's name (``o+15``, ``seed1``, ``events``)."""
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        number = str(int(value)) if float(value).is_integer() else repr(float(value))
        if key == "offset_deg" and value >= 0:
            number = "+" + number
        text = f"{LABELS[key]}{number}" if key in LABELS else f"{key}={number}"
    elif key in BARE:
        text = str(value)
    elif isinstance(value, dict):
        text = f"{key}." + ",".join(f"{k}={json.dumps(v)}" for k, v in value.items())
    elif isinstance(value, list):
        text = f"{key}=" + ":".join(map(str, value))
    elif key in PATH_FIELDS and value is not None:
        text = f"{key}={Path(value).name}"
    else:
        text = f"{key}={json.dumps(value) if not isinstance(value, str) else value}"
    return re.sub(r"[^A-Za-z0-9._,=+-]", "_", text)


def run_name(values: dict) -> str:
    return "-".join(name_part(key, value) for key, value in values.items())


@dataclasses.dataclass
class Run:
    name: str
    values: dict          # its grid values
    config: TrainConfig
    directory: Path


# --- a run dir against the spec ---------------------------------------------------------------
def train_arguments(config: TrainConfig) -> list[str]:
    """``aec-events train`` options that give ``config``: the fields off their defaults, and
    the offset and the iterations always (train resolves those two when they are not given)."""
    words = []
    for name, f in option_fields().items():
        value = getattr(config, name)
        if value == f.default and name not in ("offset_deg", "iterations") or value in ({}, None):
            continue
        flag = f.metadata["flag"] or "--" + name.replace("_", "-")
        if isinstance(value, dict):
            words += [flag, *(f"{k}={json.dumps(v)}" for k, v in value.items())]
        elif isinstance(value, list):   # a pair's command-line text: ITER:VALUE
            words += [flag, ":".join(map(str, value))]
        else:
            words += [flag, str(value)]
    return words


def train_argv(run: Run) -> list[str]:
    """The command line that starts ``run``; checked to give exactly its config."""
    from .cli import build_parser, config_from_args
    argv = ["train", *train_arguments(run.config), "--out", str(run.directory), "--no-progress"]
    given = config_from_args(build_parser().parse_args(argv)).to_dict()
    wrong = [k for k, v in run.config.to_dict().items() if given[k] != v]
    if wrong:
        raise ConfigError(f"sweep run {run.name}: train's options cannot give its {', '.join(wrong)}")
    return argv


def differences(recorded: TrainConfig, wanted: TrainConfig) -> list[str]:
    a, b = recorded.to_dict(), wanted.to_dict()
    return [f"{k} {a[k]!r} (the spec: {b[k]!r})" for k in a if a[k] != b[k]]


def plan(run: Run) -> tuple[str, list[str] | None]:
    """What the sweep does with ``run``: ("skip", None) for a finished run, ("resume", argv)
    for one with a checkpoint, ("start", argv) otherwise. A run dir holding another run (its
    config.json differs from the spec other than by a shorter length) is a SweepError."""
    d = run.directory
    recorded = None
    if (d / "config.json").is_file():
        try:
            recorded = TrainConfig.from_dict(json.loads((d / "config.json").read_text()))
        except (json.JSONDecodeError, ConfigError) as exc:
            raise SweepError(f"{d}/config.json: not a run's config ({exc})") from None
        # a shorter run of the same config is continued to the spec's length
        wrong = differences(dataclasses.replace(recorded, iterations=run.config.iterations), run.config)
        if recorded.iterations > run.config.iterations:
            wrong.append(f"iterations {recorded.iterations} (the spec: {run.config.iterations})")
        if wrong:
            raise SweepError(f"{d} holds another run: its config.json differs from the spec in "
                             f"{'; '.join(wrong)}. Use another SWEEP_DIR, or move that run away")
        if recorded.iterations == run.config.iterations and finished(d, run.config.iterations):
            return "skip", None
    if recorded is not None and (d / "checkpoint.pt").is_file():
        return "resume", ["train", "--resume", str(d / "checkpoint.pt"), "--iterations",
                          str(run.config.iterations), "--out", str(d), "--no-progress"]
    return "start", train_argv(run)


def finished(d: Path, iterations: int) -> bool:
    """Whether ``d`` holds train's final outputs, evaluated after ``iterations`` or more."""
    if not all((d / name).is_file() for name in FINAL_FILES):
        return False
    try:
        done = json.loads((d / "eval.json").read_text())["train"]["iterations"]
    except (json.JSONDecodeError, KeyError, TypeError):
        return False
    return done >= iterations


# --- one run, in a Ray worker -----------------------------------------------------------------
@contextlib.contextmanager
def _output_to(stream):
    """Standard output and error, of this process and of the processes it starts, to ``stream``."""
    saved = []
    for fd, current in ((1, sys.stdout), (2, sys.stderr)):
        current.flush()
        saved.append(os.dup(fd))
        os.dup2(stream.fileno(), fd)
    try:
        with contextlib.redirect_stdout(stream), contextlib.redirect_stderr(stream):
            yield
    finally:
        stream.flush()
        for fd, copy, current in zip((1, 2), saved, (sys.stdout, sys.stderr)):
            current.flush()
            os.dup2(copy, fd)
            os.close(copy)


def last_lines(path: Path, n: int = ERROR_LINES) -> str:
    return "\n".join(path.read_text(errors="replace").splitlines()[-n:]) if path.is_file() else ""


def train_run(directory: str, argv: list[str]) -> dict:
    """One run: ``aec-events train`` (``cli.main``), its output appended to the run's train.log;
    on failure error.txt holds the log's last lines. Returns {"ok", "seconds", "node"}."""
    from .cli import main
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    started = time.monotonic()
    # line by line, so the log shows each checkpoint as it comes (block-buffered, a run's
    # lines came at its end)
    with open(d / LOG_FILE, "a", buffering=1) as log, _output_to(log):
        print(f"# {time.strftime('%Y-%m-%d %H:%M:%S')} on {socket.gethostname()}: aec-events "
              f"{shlex.join(argv)}", flush=True)
        try:
            code = main(argv)
        except Exception:   # the traceback is the error's record
            traceback.print_exc()
            code = 1
    if code not in (0, INTERRUPTED):   # an interrupted run is unfinished, not failed
        (d / ERROR_FILE).write_text(f"aec-events {shlex.join(argv)}\nexit status {code}\n"
                                    f"{last_lines(d / LOG_FILE)}\n")
    return {"ok": code == 0, "seconds": time.monotonic() - started, "node": socket.gethostname()}


# --- the sweep --------------------------------------------------------------------------------
def import_ray():
    try:
        import ray
    except ImportError:
        raise SweepError("aec-events sweep runs on Ray, which is not installed: "
                         "pip install 'aec-events[sweep]' (or pip install ray)") from None
    return ray


def start_ray(ray, workers: int | None, address: str | None) -> int:
    """Join the cluster at ``address``, or start a local instance with ``workers`` CPUs; the
    workers import this tree's packages (shipped). Returns the runs to keep going at once."""
    if workers is not None and workers < 1:
        raise SweepError(f"--workers must be >= 1, got {workers}")
    packages = [str(Path(importlib.util.find_spec(p).origin).parent) for p in PACKAGES]
    runtime_env = {"py_modules": packages, "excludes": ["__pycache__", "*.pyc"]}
    common = dict(runtime_env=runtime_env, log_to_driver=False, logging_level="WARNING")
    if address:
        host, _, port = address.rpartition(":")
        if host and port.isdigit():   # host:port: fail fast where nothing listens (Ray waits minutes)
            try:
                socket.create_connection((host, int(port)), timeout=10).close()
            except OSError as exc:
                raise SweepError(f"no Ray cluster at {address}: {exc}") from None
        try:
            ray.init(address=address, **common)
        except (ConnectionError, RuntimeError, ValueError) as exc:
            raise SweepError(f"cannot join the Ray cluster at {address}: {exc}") from None
        return workers or int(ray.cluster_resources().get("CPU", 1))
    workers = workers or len(os.sched_getaffinity(0))
    ray.init(address="local", num_cpus=workers, include_dashboard=False,
             object_store_memory=OBJECT_STORE_BYTES, **common)
    return workers


class Progress:
    """Runs done, running, failed and queued, with an ETA from the runs finished so far: a line
    whenever one of them changes."""

    def __init__(self, total: int, skipped: int, slots: int, log=print):
        self.total, self.skipped, self.slots, self.log = total, skipped, slots, log
        self.done, self.failed, self.seconds, self.last = skipped, 0, [], None

    def line(self, running: int, queued: int) -> str:
        eta = ""
        if self.seconds and running + queued:
            left_s = sum(self.seconds) / len(self.seconds) * math.ceil((running + queued) / self.slots)
            eta = f", ETA {int(left_s // 3600)}:{int(left_s % 3600 // 60):02d}:{int(left_s % 60):02d}"
        return (f"sweep: {self.done}/{self.total} done ({self.skipped} skipped), {running} running, "
                f"{self.failed} failed, {queued} queued{eta}")

    def show(self, running: int, queued: int) -> None:
        counts = (self.done, running, self.failed, queued)
        if counts != self.last:
            self.last = counts
            self.log(self.line(running, queued))


def run_all(todo: list, total: int, workers: int | None, address: str | None, log=print) -> int:
    """Run ``todo`` ([(run, action, argv)]) on Ray, at most ``workers`` CPUs busy (a run takes
    its threads); the Ray instance started here is shut down at the end and on Ctrl-C. Returns
    the runs that failed."""
    ray = import_ray()
    slots = start_ray(ray, workers, address)
    try:
        for run, _, _ in todo:
            if run.config.threads > slots:
                raise SweepError(f"sweep run {run.name} takes {run.config.threads} threads, more "
                                 f"than the sweep's {slots} workers")
        task = ray.remote(max_calls=1, max_retries=0)(train_run)  # a fresh process per run
        progress = Progress(total, total - len(todo), slots, log)
        return _drive(ray, task, list(todo), progress, log)
    finally:
        ray.shutdown()


def _drive(ray, task, queue: list, progress: Progress, log) -> int:
    pending = {}
    try:
        while queue or pending:
            busy = sum(run.config.threads for run, _ in pending.values())
            while queue and busy + queue[0][0].config.threads <= progress.slots:
                run, action, argv = queue.pop(0)
                (run.directory / ERROR_FILE).unlink(missing_ok=True)
                ref = task.options(num_cpus=run.config.threads).remote(str(run.directory), argv)
                pending[ref] = (run, time.monotonic())
                busy += run.config.threads
                log(f"  {action} {run.name}")
            progress.show(len(pending), len(queue))
            [ref], _ = ray.wait(list(pending), num_returns=1)
            run, started = pending.pop(ref)
            if _collect(ray, ref, run):
                progress.done += 1
                progress.seconds.append(time.monotonic() - started)
                log(f"  done {run.name} in {time.monotonic() - started:.0f} s")
            else:
                progress.failed += 1
                log(f"  FAILED {run.name}: {last_lines(run.directory / ERROR_FILE, 1) or 'interrupted'} "
                    f"({run.directory / ERROR_FILE})")
        progress.show(0, 0)
    except KeyboardInterrupt:
        for ref in pending:
            ray.cancel(ref, force=True)
        log(f"sweep: interrupted; {len(pending) + len(queue)} run(s) unfinished (a rerun resumes "
            f"them from their checkpoints)")
        raise
    return progress.failed


def _collect(ray, ref, run: Run) -> bool:
    """Whether the task of ``run`` succeeded; error.txt says why not where the task could not."""
    error = None
    try:
        result = ray.get(ref)
    except ray.exceptions.RayError as exc:   # the worker died: killed, out of memory
        error = "\n".join(str(exc).strip().splitlines()[-ERROR_LINES:]) + "\n" + last_lines(run.directory / LOG_FILE)
    else:
        if result["ok"] and not finished(run.directory, run.config.iterations):
            error = (f"the run finished on {result['node']} but {run.directory} lacks its final "
                     f"files: SWEEP_DIR must be the same shared folder on every node")
        elif not result["ok"]:
            return False   # train_run wrote error.txt
    if error is not None:
        (run.directory / ERROR_FILE).write_text(error + "\n")
    return error is None


# --- the results ------------------------------------------------------------------------------
def result_row(run: Run) -> dict:
    """The run's grid values, its status and, when finished, its metrics from eval.json."""
    row = {"name": run.name}
    for key in run.values:
        value = getattr(run.config, key)
        row[key] = json.dumps(value) if isinstance(value, dict) else value
    d = run.directory
    if finished(d, run.config.iterations):
        result = json.loads((d / "eval.json").read_text())
        cs, cg = result["cycloversion"], result["cyclovergence"]
        row.update(status="done", iterations=result["train"]["iterations"],
                   cs_rmse_deg=cs["rmse_deg"], cg_rmse_deg=cg["rmse_deg"],
                   cs_zero_torsion_rmse_deg=cs["zero_torsion_rmse_deg"],
                   cg_zero_torsion_rmse_deg=cg["zero_torsion_rmse_deg"],
                   cs_f=cs["fit"]["f"], cg_f=cg["fit"]["f"],
                   bars="yes" if bars_met(run.name, result) else "no")
    else:
        failed = (d / ERROR_FILE).is_file()
        row.update(status="failed" if failed else "unfinished",
                   error=last_lines(d / ERROR_FILE, 1) if failed else "")
        if (d / "checkpoint.pt").is_file():  # how far it got
            try:
                row["iterations"] = int(read_checkpoint(d / "checkpoint.pt")["iteration"])
            except (CheckpointError, KeyError, TypeError, ValueError):
                pass
    return row


def markdown_table(rows: list[dict], keys: list[str] | None = None) -> list[str]:
    """Markdown lines of ``rows``, one column per key (default: every key of the rows)."""
    keys = keys or list(dict.fromkeys(k for row in rows for k in row))
    return ["| " + " | ".join(keys) + " |", "|" + "---|" * len(keys),
            *("| " + " | ".join(str(row.get(k, "")) for k in keys) + " |" for row in rows)]


def write_results(rows: list[dict], grid: list[str], out: Path) -> None:
    """results.csv (every value as eval.json holds it) and results.md (rounded, and the
    settings over their seeds)."""
    columns = ["name", *grid, "status", "iterations", *METRICS, "bars", "error"]
    with open(out / "results.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, columns, restval="")
        writer.writeheader()
        writer.writerows(rows)
    shown = columns[:-1]
    lines = markdown_table([{c: f"{row[c]:.3f}" if isinstance(row.get(c), float) and c in METRICS
                             else row.get(c, "") for c in shown} for row in rows], shown)
    if "seed" in grid:
        lines += ["", OVER_SEEDS + ":", "", *markdown_table(over_seeds(rows, [k for k in grid if k != "seed"]))]
    failed = [row for row in rows if row["status"] == "failed"]
    if failed:
        lines += ["", "Failed (the last lines of the error in each run's error.txt):", ""]
        lines += [f"- `{row['name']}`: {row['error']}" for row in failed]
    (out / "results.md").write_text("\n".join(lines) + "\n")


def call_report(out: Path, log=print) -> None:
    """The sweep's report (``aec_events.report``: its figures and page) under out/report."""
    from .report import ReportError, write_report
    try:
        log(f"report: {write_report(out)}")
    except (ReportError, CheckpointError) as exc:
        log(f"report: failed ({exc}); the results are written")


def sweep_status(spec: Spec, out: Path) -> str:
    """The results of ``spec``'s runs in ``out`` as they stand (results.csv and results.md
    written anew; an unfinished run's iterations those of its checkpoint), starting nothing:
    the Markdown."""
    out = Path(out)
    if not out.is_dir():
        raise SweepError(f"{out}: no sweep there")
    rows = [result_row(run) for run in spec.runs(out)]
    write_results(rows, list(spec.grid), out)
    return (out / "results.md").read_text()


def run_sweep(spec: Spec, out: Path, workers: int | None = None, address: str | None = None,
              log=print) -> int:
    """The sweep of ``spec`` into ``out``: every run dir checked first, then the runs left on
    Ray, then results.csv, results.md and the report. Returns the runs that failed."""
    out = Path(out)
    runs = spec.runs(out)
    todo = [(run, *plan(run)) for run in runs]
    todo = [item for item in todo if item[1] != "skip"]
    out.mkdir(parents=True, exist_ok=True)
    (out / SPEC_FILE).write_text(json.dumps({**spec.to_dict(), "runs": [r.name for r in runs]}, indent=2))
    log(f"sweep: {len(runs)} runs in {out}, {len(runs) - len(todo)} finished already")
    failed = 0
    try:
        if todo:
            failed = run_all(todo, len(runs), workers, address, log)
    finally:
        sweep_status(spec, out)
        log(f"sweep: results in {out / 'results.csv'} and {out / 'results.md'}")
    call_report(out, log)
    return failed
