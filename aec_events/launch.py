"""``aec-events up``: the three nodes as separate OS processes, supervised (docs/processes.md).

``up`` hosts the zenoh router on its endpoint (default ``DEFAULT_ENDPOINT``: any outside session
that connects there sees all ``aec/**`` traffic), starts ``sensor``, ``encoder`` and
``controller`` with the run's config file, waits until each one's liveliness token is up, and
supervises them: when all have finished it exits 0; when one dies it stops the others and exits
non-zero naming it, or with ``restart="on-failure"`` starts it again from its last checkpoint
(the nodes' restart protocol, aec_events.restart: every node goes back to the fixation the new
one resumes from, in a new epoch) up to ``RESTARTS_PER_NODE`` times; Ctrl-C stops all. With a
ROS domain the nodes speak rmw_zenoh and the router stands in for ROS 2's ``rmw_zenohd`` (same
default port) for ROS 2 nodes too (docs/ros2.md); restarts are refused there
(``restart.ROS_REFUSED``).
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

from .cli import IMAGES_FLAG, endpoint_arguments
from .config import ConfigError, TrainConfig
from .restart import ROS_REFUSED
from .transport import ALIVE, DEFAULT_ENDPOINT, NODES, WAIT_S, open_session

STOP_GRACE_S = 10.0  # after SIGINT, before SIGKILL
RESTARTS = ("no", "on-failure")
RESTARTS_PER_NODE = 5  # a node that keeps dying (a fault that comes back) ends the run


def node_command(name: str, config_path: Path, endpoint: str, clock: str, out_dir: Path,
                 wait_s: float, ros_domain: int | None = None, secure=None,
                 images: bool = False, restartable: bool = False, epoch: int | None = None) -> list[str]:
    """The command line of one node, a client of ``up``'s router on ``endpoint`` (``secure``:
    the ``--secure`` config, handed on); ``restartable``: it takes part in restarts; ``epoch``:
    it is a restart, in this epoch."""
    command = [sys.executable, "-m", "aec_events.cli", name, "--config", str(config_path),
               *endpoint_arguments(connect=[endpoint], wait_s=wait_s, ros_domain=ros_domain,
                                   secure=None if secure is None else secure.path),
               "--clock", clock,
               "--out", str(out_dir), "--stats", str(out_dir / f"{name}_stats.json")]
    if images:
        command.append(IMAGES_FLAG)
    if restartable:
        command.append("--restartable")
    if epoch is not None:
        command += ["--resume", "--epoch", str(epoch)]
    return command


def stop(processes: dict) -> None:
    """SIGINT to every node still running, then SIGKILL what outlives the grace period."""
    for process in processes.values():
        if process.poll() is None:
            process.send_signal(signal.SIGINT)
    end = time.monotonic() + STOP_GRACE_S
    for process in processes.values():
        try:
            process.wait(timeout=max(end - time.monotonic(), 0.1))
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()


def up(config: TrainConfig, out_dir: Path, clock: str = "lockstep", endpoint: str = DEFAULT_ENDPOINT,
       wait_s: float = WAIT_S, log=None, record: Path | None = None, ros_domain: int | None = None,
       secure=None, images: bool = False, restart: str = "no") -> int:
    log = log or (lambda line: print(f"aec-events up: {line}", file=sys.stderr, flush=True))
    if restart not in RESTARTS:
        raise ConfigError(f"unknown restart policy {restart!r}: choose one of {', '.join(RESTARTS)}")
    if restart != "no" and clock != "lockstep":
        raise ConfigError("restarts need the lockstep clock: a real-time sensor does not send a fixation again")
    if restart != "no" and ros_domain is not None:
        raise ConfigError(ROS_REFUSED)
    restartable = restart != "no"
    if secure is not None:  # security.SecureConfig: TLS only, the router enforcing the roles
        from .security import tls_endpoints
        endpoint = tls_endpoints([endpoint])[0]
    out_dir.mkdir(parents=True, exist_ok=True)
    config_path = out_dir / "config.json"
    config_path.write_text(json.dumps(config.to_dict(), indent=2))
    router = open_session(listen=[endpoint], mode="router", secure=secure, role="router")
    alive: set[str] = set()

    def on_alive(sample):
        import zenoh
        name = str(sample.key_expr).rsplit("/", 1)[-1]
        (alive.add if sample.kind == zenoh.SampleKind.PUT else alive.discard)(name)

    watcher = router.liveliness().declare_subscriber(f"{ALIVE}/*", on_alive, history=True)
    recorder = None
    if record is not None:
        from .record_replay import ZenohRecorder, not_written_line
        recorder = ZenohRecorder(router, record, {"config": config.to_dict(), "seed": config.seed,
                                                  "clock": clock, "source": "aec-events up"},
                                 ros_domain=ros_domain)
    processes: dict[str, subprocess.Popen] = {}
    restarts = dict.fromkeys(NODES, 0)
    try:
        for name in NODES:
            processes[name] = subprocess.Popen(node_command(name, config_path, endpoint, clock, out_dir, wait_s,
                                                            ros_domain, secure, images, restartable))
            log(f"{name} started, pid {processes[name].pid}")
        log(f"router on {endpoint}; waiting for {', '.join(NODES)}")
        announced, started = False, time.monotonic()
        finished: set[str] = set()
        while True:
            if not announced and alive >= set(NODES):
                log("all nodes live")
                announced = True
            for name, process in processes.items():
                code = process.poll()
                if code is None or name in finished:
                    continue
                if code != 0 and restartable and restarts[name] < RESTARTS_PER_NODE:
                    restarts[name] += 1
                    epoch = sum(restarts.values())  # one for each restart: always a new one
                    processes[name] = subprocess.Popen(node_command(name, config_path, endpoint, clock, out_dir,
                                                                    wait_s, ros_domain, secure, images,
                                                                    restartable, epoch))
                    log(f"node {name!r} died (exit {code}); {name} restarted, pid {processes[name].pid}, "
                        f"epoch {epoch} (restart {restarts[name]} of {RESTARTS_PER_NODE})")
                    continue
                if code != 0:
                    others = [n for n in NODES if n != name and processes[n].poll() is None]
                    stop(processes)
                    log(f"node {name!r} died (exit {code}); stopped {', '.join(others) or 'nothing'}")
                    return 1
                finished.add(name)
            if finished == set(NODES):
                log(f"all nodes finished; outputs in {out_dir}")
                return 0
            if not announced and time.monotonic() - started > wait_s + 30:
                stop(processes)
                log(f"nodes not live after {wait_s:.0f} s: {', '.join(sorted(set(NODES) - alive))}")
                return 1
            time.sleep(0.05)
    except KeyboardInterrupt:
        stop(processes)
        log("interrupted; all nodes stopped")
        return 130
    finally:
        stop(processes)  # whatever ended the supervision (an error included), no node outlives it
        if recorder is not None:
            time.sleep(0.2)  # the last rewards, still on their way from the router
            summary = recorder.close()
            log(f"recorded {sum(summary['messages'].values())} messages to {record}"
                + (f"; of restarts not written: {not_written_line(summary['not_written'])}"
                   if summary["not_written"] else ""))
        watcher.undeclare()
        router.close()
